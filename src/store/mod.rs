//! The SQLite store (shell layer): materials, scans, segments with their samples,
//! interruptions, runs, jobs and models.
//!
//! One file, opened through sqlx with the settings REFERENCE §9 asks for: WAL (readers never
//! block the writer), `synchronous=NORMAL` (durable at each WAL checkpoint, fast commits), a
//! busy timeout, and `BEGIN IMMEDIATE` for every write transaction, because a deferred
//! transaction that later upgrades to a write gets `SQLITE_BUSY` without waiting. The schema
//! lives in `migrations/` and is applied on open.

pub mod codec;
mod jobs;
mod models;
pub mod owner;
pub mod pabopto_io;
mod scans;
mod segments;

pub use codec::StoredSample;
pub use jobs::{JobOutcome, JobRecord, JobStage, JobView};
pub use models::{ModelRecord, ModelView, NewModel};
pub use scans::{InterruptionRecord, NewScan, ScanRecord, ScanSource};
pub use segments::{SegmentRecord, SegmentRow};

use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::SqlitePool;
use std::path::{Path, PathBuf};
use std::time::Duration;
use thiserror::Error;

/// The default database path, relative to the working directory.
pub const DEFAULT_DB: &str = "data/goniod.db";

/// Everything that can go wrong in the store.
#[derive(Debug, Error)]
pub enum StoreError {
    #[error("cannot create the directory for database {path}: {source}")]
    CreateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("database {path}: lock file: {source}")]
    Lock {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Owner(#[from] owner::OwnerError),
    #[error("database {path}: {source}")]
    Open {
        path: PathBuf,
        #[source]
        source: sqlx::Error,
    },
    #[error("database {path}: applying migrations failed: {source}")]
    Migrate {
        path: PathBuf,
        #[source]
        source: sqlx::migrate::MigrateError,
    },
    #[error("database error: {0}")]
    Sql(#[from] sqlx::Error),
    #[error("scan {0} does not exist")]
    NoScan(i64),
    #[error("scan {scan} segment {segment}: {source}")]
    Codec {
        scan: i64,
        segment: u32,
        #[source]
        source: codec::CodecError,
    },
    #[error("scan {scan}: stored {what} is not valid JSON: {source}")]
    Json {
        scan: i64,
        what: &'static str,
        #[source]
        source: serde_json::Error,
    },
    #[error("scan {scan}: segment {segment} is already stored")]
    DuplicateSegment { scan: i64, segment: u32 },
}

impl StoreError {
    /// A failure of the medium or of contention (disk full, I/O error, locked for longer than
    /// the busy timeout, no connection to be had) rather than of the data: the same write may
    /// succeed later, so a caller that must not lose data waits and tries again.
    pub fn is_transient(&self) -> bool {
        match self {
            StoreError::Sql(e) => sql_transient(e),
            StoreError::Open { source, .. } => sql_transient(source),
            StoreError::Lock { .. } => true,
            _ => false,
        }
    }

    /// The disk (or the database's size limit) is full.
    pub fn is_disk_full(&self) -> bool {
        match self {
            StoreError::Sql(e) => sqlite_primary_code(e) == Some(SQLITE_FULL) || io_full(e),
            _ => false,
        }
    }
}

const SQLITE_BUSY: i64 = 5;
const SQLITE_LOCKED: i64 = 6;
const SQLITE_IOERR: i64 = 10;
const SQLITE_FULL: i64 = 13;
const SQLITE_CANTOPEN: i64 = 14;

/// The primary result code of an SQLite error (the extended code's low byte).
fn sqlite_primary_code(e: &sqlx::Error) -> Option<i64> {
    match e {
        sqlx::Error::Database(d) => d
            .code()
            .and_then(|c| c.parse::<i64>().ok())
            .map(|c| c & 0xff),
        _ => None,
    }
}

fn io_full(e: &sqlx::Error) -> bool {
    matches!(e, sqlx::Error::Io(io) if io.raw_os_error() == Some(libc::ENOSPC))
}

fn sql_transient(e: &sqlx::Error) -> bool {
    match e {
        sqlx::Error::Io(_) | sqlx::Error::PoolTimedOut => true,
        sqlx::Error::Database(_) => matches!(
            sqlite_primary_code(e),
            Some(SQLITE_BUSY | SQLITE_LOCKED | SQLITE_IOERR | SQLITE_FULL | SQLITE_CANTOPEN)
        ),
        _ => false,
    }
}

/// A handle on the database; cheap to clone (it wraps a connection pool).
#[derive(Clone, Debug)]
pub struct Store {
    pool: SqlitePool,
    path: PathBuf,
}

/// SQL text for a write transaction: take the write lock now, waiting up to the busy timeout.
pub(crate) const BEGIN_IMMEDIATE: &str = "BEGIN IMMEDIATE";

impl Store {
    /// Opens (creating if needed, with its parent directory) and migrates the database at `path`.
    pub async fn open(path: impl AsRef<Path>) -> Result<Store, StoreError> {
        Self::open_with_connections(path, 4).await
    }

    /// As [`Store::open`], with a pool of at most `max_connections` (at least 1). A second
    /// handle on the same file with a pool of its own keeps one client's connections free of
    /// another's queue: the run engine's checkpoint commits must not wait behind hundreds of
    /// API readers for a connection (WAL lets the readers and the writer run at once).
    pub async fn open_with_connections(
        path: impl AsRef<Path>,
        max_connections: u32,
    ) -> Result<Store, StoreError> {
        let path = path.as_ref().to_path_buf();
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| StoreError::CreateDir {
                path: path.clone(),
                source,
            })?;
        }
        let opts = SqliteConnectOptions::new()
            .filename(&path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(Duration::from_secs(10))
            .foreign_keys(true);
        // One opener at a time per file, across processes (see `owner`).
        let lock_path = path.clone();
        let _open_lock = tokio::task::spawn_blocking(move || owner::OpenLock::wait(&lock_path))
            .await
            .map_err(|e| StoreError::Lock {
                path: path.clone(),
                source: std::io::Error::other(e.to_string()),
            })?
            .map_err(|source| StoreError::Lock {
                path: path.clone(),
                source,
            })?;
        let pool = SqlitePoolOptions::new()
            .max_connections(max_connections.max(1))
            .connect_with(opts)
            .await
            .map_err(|source| StoreError::Open {
                path: path.clone(),
                source,
            })?;
        sqlx::migrate!("./migrations")
            .run(&pool)
            .await
            .map_err(|source| StoreError::Migrate {
                path: path.clone(),
                source,
            })?;
        Ok(Store { pool, path })
    }

    /// The underlying pool, for the store's own modules and the benchmarks that measure SQLite
    /// itself.
    pub fn pool(&self) -> &SqlitePool {
        &self.pool
    }

    /// Where the database file is.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Closes every connection (flushes the WAL on the last one).
    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// Returns the id of material `name`, creating it if new.
    pub async fn material_id(&self, name: &str) -> Result<i64, StoreError> {
        let mut tx = self.pool.begin_with(BEGIN_IMMEDIATE).await?;
        sqlx::query("INSERT INTO materials (name) VALUES (?) ON CONFLICT(name) DO NOTHING")
            .bind(name)
            .execute(&mut *tx)
            .await?;
        let id: i64 = sqlx::query_scalar("SELECT id FROM materials WHERE name = ?")
            .bind(name)
            .fetch_one(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn opens_with_wal_and_creates_parent() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/dir/g.db");
        let s = Store::open(&path).await.unwrap();
        let mode: String = sqlx::query_scalar("PRAGMA journal_mode")
            .fetch_one(s.pool())
            .await
            .unwrap();
        assert_eq!(mode, "wal");
        let a = s.material_id("paper").await.unwrap();
        let b = s.material_id("paper").await.unwrap();
        let c = s.material_id("glass").await.unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        s.close().await;
        // Re-opening an existing, migrated file works.
        let s = Store::open(&path).await.unwrap();
        assert_eq!(s.material_id("glass").await.unwrap(), c);
    }
}
