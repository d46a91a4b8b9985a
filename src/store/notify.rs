//! Change notices across processes: on PostgreSQL every write transaction that changes a job
//! or a scan also sends `NOTIFY goniod_events` with what changed, delivered when (and only if)
//! the transaction commits. A daemon listens (`Listener`) and republishes other processes'
//! changes on its own event hub, so its `/api/events` stream shows a job that a worker on
//! another host finished. SQLite has one owning process, which publishes its own changes, so
//! notices are a no-op there.
//!
//! A notice names only the resource (`{"origin": "...", "topic": "job", "id": 7}`); the
//! listener reads the current view from the database. Each store handle carries an origin
//! name, so a process ignores the notices it sent itself (it published those already).
//! PostgreSQL drops notices while a listener is disconnected; the listener reconnects on its
//! own, and a client that missed events rereads the REST views as after any reconnect.

use super::{Backend, Store, StoreError};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// The channel every goniod process on a database notifies and listens on.
pub const CHANNEL: &str = "goniod_events";

/// What a notice is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Topic {
    Job,
    Scan,
}

/// One change, as sent.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Notice {
    /// The sending process (see [`Store::origin`]).
    pub origin: String,
    pub topic: Topic,
    pub id: i64,
}

/// A name for this process's notices: host, process id and a random part (a restarted process
/// can reuse a pid).
pub fn new_origin() -> Arc<str> {
    let host = hostname();
    let nonce = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
        ^ (std::process::id() as u64).rotate_left(32);
    Arc::from(format!(
        "{host}-{}-{:08x}",
        std::process::id(),
        nonce as u32
    ))
}

/// The machine's host name (for lease owners and notice origins), `host` when unknown.
pub fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "host".to_string())
}

impl Store {
    /// Sends a notice about `topic` `id` from inside the caller's transaction (delivered at
    /// commit). A no-op on SQLite.
    pub(crate) async fn announce(
        &self,
        conn: &mut sqlx::AnyConnection,
        topic: Topic,
        id: i64,
    ) -> Result<(), StoreError> {
        if self.backend != Backend::Postgres {
            return Ok(());
        }
        let notice = Notice {
            origin: self.origin.to_string(),
            topic,
            id,
        };
        let payload = serde_json::to_string(&notice).unwrap_or_default();
        sqlx::query("SELECT pg_notify($1, $2)")
            .bind(CHANNEL)
            .bind(payload)
            .execute(&mut *conn)
            .await?;
        Ok(())
    }
}

/// Receives other processes' notices on a PostgreSQL database.
pub struct Listener {
    inner: sqlx::postgres::PgListener,
    origin: Arc<str>,
}

impl Listener {
    /// Listens on `store`'s database; `None` on SQLite (nothing to listen to).
    pub async fn start(store: &Store) -> Result<Option<Listener>, StoreError> {
        let super::Locator::Postgres(url) = store.locator() else {
            return Ok(None);
        };
        let mut inner = sqlx::postgres::PgListener::connect(url).await?;
        inner.listen(CHANNEL).await?;
        Ok(Some(Listener {
            inner,
            origin: store.origin.clone(),
        }))
    }

    /// The next notice another process sent. A lost connection is re-made here (notices sent
    /// meanwhile are gone); an error means it could not be.
    pub async fn next(&mut self) -> Result<Notice, StoreError> {
        loop {
            let n = self.inner.recv().await?;
            let Ok(notice) = serde_json::from_str::<Notice>(n.payload()) else {
                continue;
            };
            if *notice.origin != *self.origin {
                return Ok(notice);
            }
        }
    }
}
