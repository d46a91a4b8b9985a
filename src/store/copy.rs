//! Moving a lab's data between databases (`goniod db copy`): every row of every table, with
//! its ids, from one store to an empty one, SQLite to PostgreSQL or back.
//!
//! Rows go over in key order, a batch per transaction, parents before children (the order of
//! [`schema::TABLES`]), with every column as stored (timestamps, JSON and blobs byte for byte),
//! so the two databases' checksums ([`Store::checksums`]) agree afterwards; the copy checks
//! that itself before it reports success. PostgreSQL's identity sequences are moved past the
//! copied ids, so the next scan or job gets a fresh one.

use super::schema::{self, Table, TableSum, TABLES};
use super::{Backend, Store, StoreError};

/// Why a copy was refused or failed.
#[derive(Debug, thiserror::Error)]
pub enum CopyError {
    #[error("the target database {target} is not empty ({table} has {rows} rows): copy into a fresh database")]
    TargetNotEmpty {
        target: String,
        table: &'static str,
        rows: i64,
    },
    #[error("the copy differs from its source in table {table}: {source_sum} rows/sha256 in the source, {target_sum} in the target")]
    Mismatch {
        table: &'static str,
        source_sum: String,
        target_sum: String,
    },
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// What a copy moved.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CopyReport {
    /// Each table's rows and hash, identical on both sides.
    pub tables: Vec<TableSum>,
}

/// Copies everything in `from` into `to`, which must hold no rows yet (its schema is made when
/// it is opened). `progress` hears each table's name and the rows copied so far.
pub async fn copy(
    from: &Store,
    to: &Store,
    progress: &(dyn Fn(&str, u64) + Send + Sync),
) -> Result<CopyReport, CopyError> {
    for t in TABLES {
        let sql = format!("SELECT COUNT(*) FROM {}", t.name);
        let rows: i64 = sqlx::query_scalar(sqlx::AssertSqlSafe(sql))
            .fetch_one(to.pool())
            .await
            .map_err(StoreError::from)?;
        if rows > 0 {
            return Err(CopyError::TargetNotEmpty {
                target: to.locator().display(),
                table: t.name,
                rows,
            });
        }
    }
    for t in TABLES {
        copy_table(from, to, t, progress).await?;
        if t.identity && to.backend() == Backend::Postgres {
            let sql = format!(
                "SELECT setval(pg_get_serial_sequence('{0}', 'id'), COALESCE((SELECT MAX(id) FROM {0}), 0) + 1, false)",
                t.name
            );
            sqlx::query(sqlx::AssertSqlSafe(sql))
                .execute(to.pool())
                .await
                .map_err(StoreError::from)?;
        }
    }
    let source = from.checksums().await?;
    let target = to.checksums().await?;
    for (s, t) in source.iter().zip(&target) {
        if s != t {
            return Err(CopyError::Mismatch {
                table: s.table,
                source_sum: format!("{}/{}", s.rows, s.sha256),
                target_sum: format!("{}/{}", t.rows, t.sha256),
            });
        }
    }
    Ok(CopyReport { tables: source })
}

async fn copy_table(
    from: &Store,
    to: &Store,
    t: &Table,
    progress: &(dyn Fn(&str, u64) + Send + Sync),
) -> Result<(), StoreError> {
    let cols: Vec<&str> = t.columns.iter().map(|c| c.name).collect();
    let marks: Vec<String> = (1..=cols.len()).map(|i| format!("${i}")).collect();
    let insert = format!(
        "INSERT INTO {} ({}) VALUES ({})",
        t.name,
        cols.join(", "),
        marks.join(", ")
    );
    let mut last: Option<Vec<schema::Value>> = None;
    let mut done = 0u64;
    loop {
        let batch = from.read_batch(t, last.as_deref()).await?;
        if batch.is_empty() {
            break;
        }
        let mut tx = to.begin_write().await?;
        for row in &batch {
            let mut q = sqlx::query(sqlx::AssertSqlSafe(insert.clone()));
            for (v, c) in row.iter().zip(t.columns) {
                q = schema::bind(q, v, c.ty);
            }
            q.execute(&mut *tx).await?;
        }
        tx.commit().await?;
        done += batch.len() as u64;
        progress(t.name, done);
        if batch.len() < schema::BATCH {
            break;
        }
        last = batch.last().map(|r| schema::key_of(t, r));
    }
    Ok(())
}
