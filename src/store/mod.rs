//! The store (shell layer): materials, scans, segments with their samples, interruptions,
//! runs, jobs and models, in SQLite (the embedded default) or PostgreSQL (a lab's shared
//! database), through one set of queries (`dialect` says where the two differ).
//!
//! SQLite: one file, opened with the settings REFERENCE §9 asks for: WAL (readers never block
//! the writer), `synchronous=NORMAL` (durable at each WAL checkpoint, fast commits), a busy
//! timeout, and `BEGIN IMMEDIATE` for every write transaction, because a deferred transaction
//! that later upgrades to a write gets `SQLITE_BUSY` without waiting.
//! PostgreSQL: a server that several daemons and workers share; job claims skip rows another
//! worker has locked, and every change to a job or scan is announced with `NOTIFY` so other
//! processes' event streams see it (`notify`).
//! The schemas live in `migrations/sqlite/` and `migrations/postgres/` and are applied on open.

mod bench;
pub mod catalogue;
pub mod codec;
pub mod copy;
pub mod dialect;
pub mod instrument;
mod jobs;
mod models;
pub mod notify;
pub mod owner;
pub mod pabopto_io;
mod scans;
pub mod schema;
pub mod scratch;
mod segments;

pub use codec::StoredSample;
pub use jobs::{JobOutcome, JobRecord, JobStage, JobView};
pub use models::{ModelRecord, ModelView, NewModel};
pub use scans::{InterruptionRecord, NewScan, ScanRecord, ScanSource};
pub use segments::{SegmentRecord, SegmentRow};

pub use dialect::{Backend, Locator};

use sqlx::any::AnyPoolOptions;
use sqlx::sqlite::SqliteConnectOptions;
use sqlx::AnyPool;
use sqlx::{ConnectOptions, Executor, Transaction};
use std::path::{Path, PathBuf};
use std::sync::Arc;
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
    #[error("instrument {0:?} is already measured by another goniod daemon on this database; give each instrument its own `[device] instrument` name")]
    InstrumentBusy(String),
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

/// The server's own error, when the error came from PostgreSQL.
fn pg_error(e: &sqlx::Error) -> Option<&sqlx::postgres::PgDatabaseError> {
    match e {
        sqlx::Error::Database(d) => d.try_downcast_ref::<sqlx::postgres::PgDatabaseError>(),
        _ => None,
    }
}

/// The primary result code of an SQLite error (the extended code's low byte).
fn sqlite_primary_code(e: &sqlx::Error) -> Option<i64> {
    if pg_error(e).is_some() {
        return None;
    }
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
        || pg_error(e).is_some_and(|p| p.code() == "53100")
}

/// SQLSTATE classes of PostgreSQL errors that a retry can outlive: the connection (08), the
/// server shutting down or starting (57P01..57P03), resources (53: disk full, out of memory,
/// too many connections) and the losers of a serialisation or deadlock (40001, 40P01).
fn pg_transient(code: &str) -> bool {
    code.starts_with("08")
        || code.starts_with("53")
        || matches!(code, "57P01" | "57P02" | "57P03" | "40001" | "40P01")
}

fn sql_transient(e: &sqlx::Error) -> bool {
    match e {
        sqlx::Error::Io(_)
        | sqlx::Error::PoolTimedOut
        | sqlx::Error::Protocol(_)
        | sqlx::Error::WorkerCrashed => true,
        sqlx::Error::Database(_) => {
            if let Some(p) = pg_error(e) {
                return pg_transient(p.code());
            }
            matches!(
                sqlite_primary_code(e),
                Some(SQLITE_BUSY | SQLITE_LOCKED | SQLITE_IOERR | SQLITE_FULL | SQLITE_CANTOPEN)
            )
        }
        _ => false,
    }
}

/// A handle on the database; cheap to clone (it wraps a connection pool).
#[derive(Clone, Debug)]
pub struct Store {
    pool: AnyPool,
    backend: Backend,
    locator: Arc<Locator>,
    /// Names this process in the notices it sends, so its own come back to it ignored
    /// (`notify`).
    origin: Arc<str>,
}

/// Per-connection settings of an SQLite connection. `busy_timeout` first, so switching to WAL
/// (persistent in the file, a no-op once done) waits for a writer instead of failing.
const SQLITE_SETTINGS: &str = "PRAGMA busy_timeout = 10000; PRAGMA journal_mode = WAL; \
     PRAGMA synchronous = NORMAL; PRAGMA foreign_keys = ON;";

impl Store {
    /// Opens (creating if needed) and migrates the database `db` names: an SQLite file (a plain
    /// path, created with its parent directory; or `sqlite://path`) or a PostgreSQL server
    /// (`postgres://user@host:port/database`).
    pub async fn open(db: impl AsRef<Path>) -> Result<Store, StoreError> {
        Self::open_with_connections(db, 4).await
    }

    /// As [`Store::open`], with a pool of at most `max_connections` (at least 1). A second
    /// handle on the same database with a pool of its own keeps one client's connections free
    /// of another's queue: the run engine's checkpoint commits must not wait behind hundreds of
    /// API readers for a connection.
    pub async fn open_with_connections(
        db: impl AsRef<Path>,
        max_connections: u32,
    ) -> Result<Store, StoreError> {
        let locator = Locator::from_path(db.as_ref());
        Self::connect(&locator, max_connections).await
    }

    /// Opens the database `locator` names (see [`Store::open`]).
    pub async fn connect(locator: &Locator, max_connections: u32) -> Result<Store, StoreError> {
        Self::connect_waiting(locator, max_connections, Duration::from_secs(10)).await
    }

    /// As [`Store::connect`], with a call on PostgreSQL waiting at most `acquire` for a
    /// connection (a server that is down answers with an error after that long). The run
    /// engine's store waits briefly: while the server is away it holds its segments and goes
    /// on measuring instead of waiting.
    pub async fn connect_waiting(
        locator: &Locator,
        max_connections: u32,
        acquire: Duration,
    ) -> Result<Store, StoreError> {
        sqlx::any::install_default_drivers();
        let (pool, backend) = match locator {
            Locator::Sqlite(path) => (open_sqlite(path, max_connections).await?, Backend::Sqlite),
            Locator::Postgres(url) => (
                open_postgres(url, max_connections, acquire).await?,
                Backend::Postgres,
            ),
        };
        Ok(Store {
            pool,
            backend,
            locator: Arc::new(locator.clone()),
            origin: notify::new_origin(),
        })
    }

    /// The underlying pool, for the store's own modules and the benchmarks that measure the
    /// database itself.
    pub fn pool(&self) -> &AnyPool {
        &self.pool
    }

    /// Which database this is.
    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// Where the database is.
    pub fn locator(&self) -> &Locator {
        &self.locator
    }

    /// Where the database file is (SQLite), or the server's URL without its password.
    pub fn path(&self) -> PathBuf {
        match &*self.locator {
            Locator::Sqlite(p) => p.clone(),
            Locator::Postgres(_) => PathBuf::from(self.locator.display()),
        }
    }

    /// This process's name in the notices it sends.
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// The query text for this store's database (see `dialect`).
    pub(crate) fn sql(
        &self,
        text: &'static str,
    ) -> sqlx::AssertSqlSafe<std::borrow::Cow<'static, str>> {
        sqlx::AssertSqlSafe(self.backend.sql(text))
    }

    /// Opens a write transaction (see [`Backend::begin_write`]).
    pub(crate) async fn begin_write(&self) -> Result<Transaction<'static, sqlx::Any>, sqlx::Error> {
        self.pool.begin_with(self.backend.begin_write()).await
    }

    /// Closes every connection (flushes SQLite's WAL on the last one).
    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// Returns the id of material `name`, creating it if new.
    pub async fn material_id(&self, name: &str) -> Result<i64, StoreError> {
        let mut tx = self.begin_write().await?;
        sqlx::query("INSERT INTO materials (name) VALUES ($1) ON CONFLICT(name) DO NOTHING")
            .bind(name)
            .execute(&mut *tx)
            .await?;
        let id: i64 = sqlx::query_scalar("SELECT id FROM materials WHERE name = $1")
            .bind(name)
            .fetch_one(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(id)
    }
}

async fn open_sqlite(path: &Path, max_connections: u32) -> Result<AnyPool, StoreError> {
    let path = path.to_path_buf();
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| StoreError::CreateDir {
            path: path.clone(),
            source,
        })?;
    }
    let url = SqliteConnectOptions::new()
        .filename(&path)
        .create_if_missing(true)
        .to_url_lossy();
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
    let pool = AnyPoolOptions::new()
        .max_connections(max_connections.max(1))
        .after_connect(|conn, _meta| {
            Box::pin(async move {
                conn.execute(SQLITE_SETTINGS).await?;
                Ok(())
            })
        })
        .connect(url.as_str())
        .await
        .map_err(|source| StoreError::Open {
            path: path.clone(),
            source,
        })?;
    sqlx::migrate!("./migrations/sqlite")
        .run(&pool)
        .await
        .map_err(|source| StoreError::Migrate {
            path: path.clone(),
            source,
        })?;
    Ok(pool)
}

async fn open_postgres(
    url: &str,
    max_connections: u32,
    acquire: Duration,
) -> Result<AnyPool, StoreError> {
    let shown = PathBuf::from(dialect::redact(url));
    let pool = AnyPoolOptions::new()
        .max_connections(max_connections.max(1))
        .acquire_timeout(acquire)
        .after_connect(|conn, _meta| {
            Box::pin(async move {
                // A process stopped inside a transaction (SIGSTOP, a hung host) would hold its
                // row locks, and so its job, forever: the server ends such a session.
                conn.execute("SET idle_in_transaction_session_timeout = '30s'")
                    .await?;
                Ok(())
            })
        })
        .connect(url)
        .await
        .map_err(|source| StoreError::Open {
            path: shown.clone(),
            source,
        })?;
    // Two processes opening a fresh database at once: the migrator takes PostgreSQL's
    // advisory lock, so one applies the schema and the other waits for it.
    sqlx::migrate!("./migrations/postgres")
        .run(&pool)
        .await
        .map_err(|source| StoreError::Migrate {
            path: shown,
            source,
        })?;
    Ok(pool)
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

    #[tokio::test]
    async fn materials_are_found_or_made_once_on_each_database() {
        for t in testing::test_stores("materials_once").await {
            let s = &t.store;
            let a = s.material_id("paper").await.unwrap();
            let b = s.material_id("paper").await.unwrap();
            let c = s.material_id("glass").await.unwrap();
            assert_eq!(a, b, "{:?}", s.backend());
            assert_ne!(a, c);
        }
    }

    #[test]
    fn postgres_errors_are_classified_by_sqlstate() {
        assert!(pg_transient("08006"));
        assert!(pg_transient("57P01"));
        assert!(pg_transient("53100"));
        assert!(pg_transient("40001"));
        assert!(!pg_transient("23505"));
        assert!(!pg_transient("42P01"));
    }
}

/// Stores for the library's own tests: every test that takes its store from here runs on a
/// fresh SQLite file and, when a PostgreSQL test server is configured (`scratch`), on a fresh
/// PostgreSQL database too.
#[cfg(test)]
pub(crate) mod testing {
    use super::Store;

    /// A store and what keeps it alive (the SQLite file's directory).
    pub struct TestStore {
        pub store: Store,
        _dir: Option<tempfile::TempDir>,
    }

    /// One store per database the tests can reach.
    pub async fn test_stores(test: &str) -> Vec<TestStore> {
        let dir = tempfile::tempdir().expect("temporary directory");
        let sqlite = Store::open(dir.path().join("t.db"))
            .await
            .expect("open SQLite");
        let mut out = vec![TestStore {
            store: sqlite,
            _dir: Some(dir),
        }];
        if let Some(server) = super::scratch::server_for_test(test) {
            let url = super::scratch::create_database(&server, test)
                .await
                .expect("create a PostgreSQL test database");
            let pg = Store::open(&url).await.expect("open PostgreSQL");
            out.push(TestStore {
                store: pg,
                _dir: None,
            });
        }
        out
    }
}
