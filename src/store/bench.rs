//! What the storage benchmarks (`goniod bench store`) measure beside the store's own calls:
//! the alternative layout of one row per sample that the one-BLOB-per-segment design was
//! chosen over, and a WAL checkpoint before the file's size is read. Here so that all SQL stays
//! in `store/`.

use super::{Backend, Store, StoreError, StoredSample};

impl Store {
    /// Folds SQLite's WAL back into the database file, so its size on disk is the data's
    /// (nothing to do on PostgreSQL).
    pub async fn checkpoint(&self) -> Result<(), StoreError> {
        if self.backend == Backend::Sqlite {
            sqlx::query("PRAGMA wal_checkpoint(TRUNCATE)")
                .execute(&self.pool)
                .await?;
        }
        Ok(())
    }

    /// Creates the one-row-per-sample table the benchmark compares against.
    pub async fn create_row_layout(&self) -> Result<(), StoreError> {
        sqlx::query(
            "CREATE TABLE bench_samples (scan_id BIGINT NOT NULL, seg_index BIGINT NOT NULL,
                seq BIGINT NOT NULL, time_s DOUBLE PRECISION, theta DOUBLE PRECISION NOT NULL,
                phi DOUBLE PRECISION NOT NULL, raw DOUBLE PRECISION, range BIGINT,
                bsdf DOUBLE PRECISION NOT NULL, flags BIGINT NOT NULL,
                PRIMARY KEY (scan_id, seg_index, seq))",
        )
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    /// Writes one segment's samples as rows, `batch` rows per INSERT, in one transaction.
    pub async fn insert_row_layout(
        &self,
        scan: i64,
        seg_index: i64,
        samples: &[StoredSample],
        batch: usize,
    ) -> Result<(), StoreError> {
        const COLS: usize = 10;
        let mut tx = self.begin_write().await?;
        for chunk in samples.chunks(batch.max(1)) {
            let rows: Vec<String> = (0..chunk.len())
                .map(|r| {
                    let marks: Vec<String> =
                        (1..=COLS).map(|c| format!("${}", r * COLS + c)).collect();
                    format!("({})", marks.join(", "))
                })
                .collect();
            let sql = format!(
                "INSERT INTO bench_samples (scan_id, seg_index, seq, time_s, theta, phi, raw, range, bsdf, flags) VALUES {}",
                rows.join(", ")
            );
            let mut q = sqlx::query(sqlx::AssertSqlSafe(sql));
            for x in chunk {
                q = q
                    .bind(scan)
                    .bind(seg_index)
                    .bind(x.seq as i64)
                    .bind(x.time_s)
                    .bind(x.outgoing.theta)
                    .bind(x.outgoing.phi)
                    .bind(x.raw)
                    .bind(x.range as i64)
                    .bind(x.bsdf)
                    .bind(x.flags as i64);
            }
            q.execute(&mut *tx).await?;
        }
        tx.commit().await?;
        Ok(())
    }
}
