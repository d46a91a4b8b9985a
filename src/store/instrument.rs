//! One daemon per instrument on a shared database.
//!
//! On SQLite the database file has one owner at a time (`owner`), which settles it. On
//! PostgreSQL several daemons share the database, one per instrument: each holds a session
//! advisory lock on its instrument's name for as long as it runs, on a connection of its own,
//! so a second daemon configured with the same instrument is refused instead of resuming the
//! first one's scans. The server releases the lock when that connection ends (the daemon
//! exits or dies, or the server restarts). A keeper task watches the connection and, once it
//! is lost, takes the lock again as soon as the server answers; if another daemon took the
//! instrument meanwhile, the lock's state says so and the run engine measures nothing (see
//! [`LockState`]).

use super::{Locator, Store, StoreError};
use crate::backoff::Backoff;
use sqlx::Connection;
use std::time::Duration;
use tokio::sync::watch;

/// How often the keeper checks that the lock's connection is alive.
const KEEP_POLL: Duration = Duration::from_secs(1);
/// Bound on that check: a server that does not answer within it counts as lost.
const KEEP_TIMEOUT: Duration = Duration::from_secs(5);
/// Waits between two attempts to take the lock again.
const RETAKE: Backoff = Backoff::new(Duration::from_millis(250), Duration::from_secs(5));

/// Whether this daemon holds its instrument's lock.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LockState {
    /// Held (or not needed: SQLite).
    Held,
    /// The lock's connection was lost (the server restarted or cannot be reached); it is
    /// taken again when the server answers. Nothing of the instrument's is written meanwhile.
    Reconnecting(String),
    /// Another daemon took the instrument while the lock was lost: this one must not measure
    /// until it gets the lock back (it keeps trying).
    TakenByOther,
}

impl LockState {
    /// Why the instrument's scans must not be written now, if so.
    pub fn problem(&self, instrument: &str) -> Option<String> {
        match self {
            LockState::Held => None,
            LockState::Reconnecting(e) => Some(format!(
                "instrument lock of {instrument:?} lost with its connection ({e}); taking it again"
            )),
            LockState::TakenByOther => Some(format!(
                "instrument {instrument:?} was taken by another goniod daemon while the database \
                 was unreachable; this daemon measures nothing until it has the instrument back"
            )),
        }
    }
}

/// The held instrument lock; dropping it releases it.
pub struct InstrumentLock {
    state: watch::Receiver<LockState>,
    keeper: Option<tokio::task::JoinHandle<()>>,
}

impl std::fmt::Debug for InstrumentLock {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("InstrumentLock")
            .field("state", &*self.state.borrow())
            .finish_non_exhaustive()
    }
}

impl InstrumentLock {
    /// The lock's state, as it changes.
    pub fn state(&self) -> watch::Receiver<LockState> {
        self.state.clone()
    }
}

impl Drop for InstrumentLock {
    fn drop(&mut self) {
        // The keeper owns the connection: ending it closes the session, which releases the lock.
        if let Some(k) = self.keeper.take() {
            k.abort();
        }
    }
}

/// The advisory lock's key for instrument `name`.
const TRY_LOCK: &str =
    "SELECT pg_try_advisory_lock(hashtextextended('goniod instrument ' || $1, 0))";

/// Connects and tries the lock once: the connection that holds it, or `None` when another
/// session holds it.
async fn try_lock(
    url: &str,
    name: &str,
) -> Result<Option<sqlx::postgres::PgConnection>, sqlx::Error> {
    let mut conn = sqlx::postgres::PgConnection::connect(url).await?;
    let got: bool = sqlx::query_scalar(TRY_LOCK)
        .bind(name)
        .fetch_one(&mut conn)
        .await?;
    Ok(got.then_some(conn))
}

/// Watches the lock's connection; once it is lost, takes the lock again with backoff.
async fn keep(
    url: String,
    name: String,
    conn: sqlx::postgres::PgConnection,
    tx: watch::Sender<LockState>,
) {
    let mut conn = Some(conn);
    let mut delay = RETAKE.first;
    loop {
        match conn.as_mut() {
            Some(c) => {
                tokio::time::sleep(KEEP_POLL).await;
                let alive = tokio::time::timeout(KEEP_TIMEOUT, sqlx::query("SELECT 1").execute(c))
                    .await
                    .map_err(|_| format!("no answer within {KEEP_TIMEOUT:?}"))
                    .and_then(|r| r.map(|_| ()).map_err(|e| e.to_string()));
                if let Err(e) = alive {
                    tracing::warn!(instrument = %name, error = %e, "instrument lock lost with its connection; taking it again when the server answers");
                    tx.send_replace(LockState::Reconnecting(e));
                    conn = None;
                    delay = RETAKE.first;
                }
            }
            None => {
                match tokio::time::timeout(KEEP_TIMEOUT, try_lock(&url, &name)).await {
                    Ok(Ok(Some(c))) => {
                        tracing::info!(instrument = %name, "instrument lock taken again");
                        tx.send_replace(LockState::Held);
                        conn = Some(c);
                        continue;
                    }
                    Ok(Ok(None)) => {
                        if *tx.borrow() != LockState::TakenByOther {
                            tracing::error!(instrument = %name, "another goniod daemon took this instrument while the database was unreachable: this one measures nothing until it has it back");
                            tx.send_replace(LockState::TakenByOther);
                        }
                    }
                    Ok(Err(_)) | Err(_) => {}
                }
                tokio::time::sleep(delay).await;
                delay = RETAKE.after(delay);
            }
        }
    }
}

impl Store {
    /// Takes the lock of instrument `name` (a no-op on SQLite, see the module doc), and keeps
    /// it through server restarts on a task of its own (call from within a Tokio runtime).
    pub async fn lock_instrument(&self, name: &str) -> Result<InstrumentLock, StoreError> {
        let Locator::Postgres(url) = self.locator() else {
            let (_tx, state) = watch::channel(LockState::Held);
            return Ok(InstrumentLock {
                state,
                keeper: None,
            });
        };
        let Some(conn) = try_lock(url, name).await? else {
            return Err(StoreError::InstrumentBusy(name.to_string()));
        };
        let (tx, state) = watch::channel(LockState::Held);
        let keeper = tokio::spawn(keep(url.clone(), name.to_string(), conn, tx));
        Ok(InstrumentLock {
            state,
            keeper: Some(keeper),
        })
    }
}
