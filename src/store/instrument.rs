//! One daemon per instrument on a shared database.
//!
//! On SQLite the database file has one owner at a time (`owner`), which settles it. On
//! PostgreSQL several daemons share the database, one per instrument: each holds a session
//! advisory lock on its instrument's name for as long as it runs, on a connection of its own,
//! so a second daemon configured with the same instrument is refused instead of resuming the
//! first one's scans. The server releases the lock when that connection ends (the daemon
//! exits or dies); after a server restart the lock is gone until the daemon restarts.

use super::{Locator, Store, StoreError};
use sqlx::Connection;

/// The held instrument lock; dropping it releases it.
pub struct InstrumentLock {
    _conn: Option<sqlx::postgres::PgConnection>,
}

impl std::fmt::Debug for InstrumentLock {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("InstrumentLock").finish_non_exhaustive()
    }
}

impl Store {
    /// Takes the lock of instrument `name` (a no-op on SQLite, see the module doc).
    pub async fn lock_instrument(&self, name: &str) -> Result<InstrumentLock, StoreError> {
        let Locator::Postgres(url) = self.locator() else {
            return Ok(InstrumentLock { _conn: None });
        };
        let mut conn = sqlx::postgres::PgConnection::connect(url).await?;
        let got: bool = sqlx::query_scalar(
            "SELECT pg_try_advisory_lock(hashtextextended('goniod instrument ' || $1, 0))",
        )
        .bind(name)
        .fetch_one(&mut conn)
        .await?;
        if !got {
            return Err(StoreError::InstrumentBusy(name.to_string()));
        }
        Ok(InstrumentLock { _conn: Some(conn) })
    }
}
