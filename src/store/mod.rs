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
pub mod pabopto_io;
mod scans;
mod segments;

pub use codec::StoredSample;
pub use jobs::{JobRecord, ModelRecord, NewModel};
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
        let pool = SqlitePoolOptions::new()
            .max_connections(max_connections.max(1))
            .connect_with(opts)
            .await
            .map_err(|source| StoreError::Open {
                path: path.clone(),
                source,
            })?;
        // SQLite migrations take no lock across processes: when two processes open a fresh
        // file at once, the slower one can find a table the faster one just created. The
        // faster one's migration commits atomically, so looking again sees it applied.
        let migrator = sqlx::migrate!("./migrations");
        let mut attempt = 0;
        loop {
            match migrator.run(&pool).await {
                Ok(()) => break,
                Err(_) if attempt < 20 => {
                    attempt += 1;
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
                Err(source) => {
                    return Err(StoreError::Migrate {
                        path: path.clone(),
                        source,
                    })
                }
            }
        }
        Ok(Store { pool, path })
    }

    /// The underlying pool, for the few callers (benchmarks, later issues) that need raw SQL.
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
