//! The job queue in SQLite: claim, lease with heartbeat, bounded retries with backoff.
//!
//! A claim is one `UPDATE ... RETURNING` inside `BEGIN IMMEDIATE`, so two workers (even in two
//! processes) can never take the same job. A running job holds a lease that its worker renews
//! by heartbeat; a lease that expires (the worker or the whole daemon died) makes the job
//! claimable again, and at start-up such jobs are put back in the queue explicitly. A failure
//! below `max_attempts` requeues the job after an exponential backoff with its error kept; at
//! the limit the job fails for good, error kept.

use crate::store::{JobRecord, Store, StoreError};
use sqlx::Row;

/// SQLite's "now" as the store writes timestamps; a macro so SQL stays a static string.
macro_rules! now {
    () => {
        "strftime('%Y-%m-%dT%H:%M:%fZ', 'now')"
    };
}

/// Outcome of a job run, as the queue records it.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    Done { model_id: i64 },
    Failed { error: String, retry: bool },
}

/// What a job looks like to the API.
#[derive(Clone, Debug, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct JobView {
    pub id: i64,
    pub kind: String,
    pub scans: Vec<i64>,
    /// `queued`, `running`, `done` or `failed`.
    pub state: String,
    /// 0..1.
    pub progress: f64,
    pub attempts: i64,
    pub error: Option<String>,
    /// The model the job produced, once done.
    pub model: Option<i64>,
    #[schema(value_type = Object)]
    pub options: serde_json::Value,
    /// When the job was queued (RFC 3339, UTC).
    pub created_at: String,
    /// When its latest run began; null while it has never run (or for jobs finished before
    /// goniod recorded it).
    pub started_at: Option<String>,
    /// When it ended `done` or `failed`; null until then.
    pub finished_at: Option<String>,
}

fn view_from_row(r: &sqlx::sqlite::SqliteRow) -> Result<JobView, sqlx::Error> {
    let ids: String = r.try_get("scan_ids_json")?;
    let opts: String = r.try_get("options_json")?;
    Ok(JobView {
        id: r.try_get("id")?,
        kind: r.try_get("kind")?,
        scans: serde_json::from_str(&ids).unwrap_or_default(),
        state: r.try_get("state")?,
        progress: r.try_get("progress")?,
        attempts: r.try_get("attempts")?,
        error: r.try_get("last_error")?,
        model: r.try_get("model_id")?,
        options: serde_json::from_str(&opts).unwrap_or(serde_json::Value::Null),
        created_at: r.try_get("created_at")?,
        started_at: r.try_get("started_at")?,
        finished_at: r.try_get("finished_at")?,
    })
}

fn record_from_view(v: &JobView, owner: Option<String>) -> JobRecord {
    JobRecord {
        id: v.id,
        kind: v.kind.clone(),
        scan_ids: v.scans.clone(),
        options_json: v.options.to_string(),
        state: v.state.clone(),
        lease_owner: owner,
        attempts: v.attempts,
        last_error: v.error.clone(),
        progress_json: None,
        model_id: v.model,
    }
}

/// Queue operations over the store's `jobs` table.
#[derive(Clone, Debug)]
pub struct Queue {
    store: Store,
}

impl Queue {
    pub fn new(store: Store) -> Queue {
        Queue { store }
    }

    pub fn store(&self) -> &Store {
        &self.store
    }

    /// Adds a job; returns its id.
    pub async fn enqueue(
        &self,
        kind: &str,
        scans: &[i64],
        options: &serde_json::Value,
        max_attempts: i64,
    ) -> Result<i64, StoreError> {
        let ids = serde_json::to_string(scans).unwrap_or_else(|_| "[]".into());
        let mut tx = self.store.pool().begin_with("BEGIN IMMEDIATE").await?;
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO jobs (kind, scan_ids_json, options_json, max_attempts) VALUES (?, ?, ?, ?) RETURNING id",
        )
        .bind(kind)
        .bind(ids)
        .bind(options.to_string())
        .bind(max_attempts.max(1))
        .fetch_one(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(id)
    }

    /// Claims the oldest claimable job for `owner` with a lease of `lease_s` seconds:
    /// a queued job past its backoff, or a running one whose lease has expired.
    pub async fn claim(&self, owner: &str, lease_s: f64) -> Result<Option<JobRecord>, StoreError> {
        let mut tx = self.store.pool().begin_with("BEGIN IMMEDIATE").await?;
        let sql = concat!("UPDATE jobs SET state = 'running', lease_owner = ?1, attempts = attempts + 1,
                 lease_expires_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now', printf('+%f seconds', ?2)),
                 updated_at = ", now!(), "
             WHERE id = (SELECT id FROM jobs
                 WHERE (state = 'queued' AND (not_before IS NULL OR not_before <= ", now!(), "))
                    OR (state = 'running' AND lease_expires_at < ", now!(), ")
                 ORDER BY id LIMIT 1)
             RETURNING *");
        let row = sqlx::query(sql)
            .bind(owner)
            .bind(lease_s)
            .fetch_optional(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(match row {
            Some(r) => Some(record_from_view(
                &view_from_row(&r)?,
                Some(owner.to_string()),
            )),
            None => None,
        })
    }

    /// Renews a lease; false if the job is no longer ours (it expired and was taken over).
    pub async fn heartbeat(&self, id: i64, owner: &str, lease_s: f64) -> Result<bool, StoreError> {
        let mut tx = self.store.pool().begin_with("BEGIN IMMEDIATE").await?;
        let sql = concat!("UPDATE jobs SET lease_expires_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now', printf('+%f seconds', ?1)),
                 updated_at = ", now!(), "
             WHERE id = ?2 AND lease_owner = ?3 AND state = 'running'");
        let n = sqlx::query(sql)
            .bind(lease_s)
            .bind(id)
            .bind(owner)
            .execute(&mut *tx)
            .await?
            .rows_affected();
        tx.commit().await?;
        Ok(n == 1)
    }

    /// Records progress (0..1) of a job we hold.
    pub async fn set_progress(
        &self,
        id: i64,
        owner: &str,
        progress: f64,
    ) -> Result<(), StoreError> {
        let p = if progress.is_finite() {
            progress.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let mut tx = self.store.pool().begin_with("BEGIN IMMEDIATE").await?;
        sqlx::query("UPDATE jobs SET progress = ? WHERE id = ? AND lease_owner = ?")
            .bind(p)
            .bind(id)
            .bind(owner)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(())
    }

    /// Ends a run of a job we hold. A retryable failure below the attempt limit goes back to
    /// the queue after `backoff_s * 2^(attempts-1)` seconds; otherwise the job ends `failed`.
    /// Returns the job's new state.
    pub async fn finish(
        &self,
        id: i64,
        owner: &str,
        outcome: &Outcome,
        backoff_s: f64,
    ) -> Result<String, StoreError> {
        let mut tx = self.store.pool().begin_with("BEGIN IMMEDIATE").await?;
        let row = sqlx::query("SELECT attempts, max_attempts, lease_owner FROM jobs WHERE id = ?")
            .bind(id)
            .fetch_optional(&mut *tx)
            .await?;
        let Some(row) = row else {
            tx.rollback().await?;
            return Ok("missing".into());
        };
        let lease_owner: Option<String> = row.try_get("lease_owner")?;
        if lease_owner.as_deref() != Some(owner) {
            // The lease expired and another worker owns the job now: its result wins.
            tx.rollback().await?;
            return Ok("lost".into());
        }
        let attempts: i64 = row.try_get("attempts")?;
        let max_attempts: i64 = row.try_get("max_attempts")?;
        let state = match outcome {
            Outcome::Done { model_id } => {
                sqlx::query(concat!(
                    "UPDATE jobs SET state = 'done', model_id = ?, progress = 1, last_error = NULL,
                         lease_owner = NULL, lease_expires_at = NULL, updated_at = ",
                    now!(),
                    " WHERE id = ?"
                ))
                .bind(model_id)
                .bind(id)
                .execute(&mut *tx)
                .await?;
                "done"
            }
            Outcome::Failed { error, retry } if *retry && attempts < max_attempts => {
                let delay = backoff_s * 2f64.powi((attempts - 1).clamp(0, 20) as i32);
                sqlx::query(concat!("UPDATE jobs SET state = 'queued', last_error = ?, lease_owner = NULL,
                         lease_expires_at = NULL,
                         not_before = strftime('%Y-%m-%dT%H:%M:%fZ', 'now', printf('+%f seconds', ?)),
                         updated_at = ", now!(), " WHERE id = ?"))
                .bind(error)
                .bind(delay)
                .bind(id)
                .execute(&mut *tx)
                .await?;
                "queued"
            }
            Outcome::Failed { error, .. } => {
                sqlx::query(concat!(
                    "UPDATE jobs SET state = 'failed', last_error = ?, lease_owner = NULL,
                         lease_expires_at = NULL, updated_at = ",
                    now!(),
                    " WHERE id = ?"
                ))
                .bind(error)
                .bind(id)
                .execute(&mut *tx)
                .await?;
                "failed"
            }
        };
        tx.commit().await?;
        Ok(state.to_string())
    }

    /// At start-up: jobs whose lease expired while no daemon was running go back to the queue
    /// (their attempt still counts). Returns how many.
    pub async fn requeue_expired(&self) -> Result<u64, StoreError> {
        let mut tx = self.store.pool().begin_with("BEGIN IMMEDIATE").await?;
        let n = sqlx::query(concat!(
            "UPDATE jobs SET state = 'queued', lease_owner = NULL, lease_expires_at = NULL,
                 last_error = COALESCE(last_error, 'lease expired: the worker stopped mid-job'),
                 updated_at = ",
            now!(),
            "
             WHERE state = 'running' AND lease_expires_at < ",
            now!(),
            ""
        ))
        .execute(&mut *tx)
        .await?
        .rows_affected();
        tx.commit().await?;
        Ok(n)
    }

    /// One job as the API shows it.
    pub async fn get(&self, id: i64) -> Result<Option<JobView>, StoreError> {
        let row = sqlx::query("SELECT * FROM jobs WHERE id = ?")
            .bind(id)
            .fetch_optional(self.store.pool())
            .await?;
        Ok(row.as_ref().map(view_from_row).transpose()?)
    }

    /// Every job, oldest first.
    pub async fn list(&self) -> Result<Vec<JobView>, StoreError> {
        let rows = sqlx::query("SELECT * FROM jobs ORDER BY id")
            .fetch_all(self.store.pool())
            .await?;
        Ok(rows.iter().map(view_from_row).collect::<Result<_, _>>()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    async fn queue() -> (tempfile::TempDir, Queue) {
        let dir = tempfile::tempdir().unwrap();
        let s = Store::open(dir.path().join("q.db")).await.unwrap();
        (dir, Queue::new(s))
    }

    #[tokio::test]
    async fn job_views_carry_created_started_and_finished_times() {
        let (_d, q) = queue().await;
        let id = q
            .enqueue("walter", &[1], &serde_json::json!({}), 2)
            .await
            .unwrap();
        let v = q.get(id).await.unwrap().unwrap();
        assert!(
            v.created_at.ends_with('Z') && v.created_at.contains('T'),
            "{v:?}"
        );
        assert_eq!(
            (v.started_at.as_deref(), v.finished_at.as_deref()),
            (None, None)
        );
        q.claim("w", 60.0).await.unwrap().unwrap();
        let v = q.get(id).await.unwrap().unwrap();
        let first_start = v.started_at.clone().expect("started_at once claimed");
        assert!(first_start >= v.created_at, "{v:?}");
        assert!(v.finished_at.is_none());
        // A retryable failure requeues: still no finish time.
        let failed = Outcome::Failed {
            error: "x".into(),
            retry: true,
        };
        assert_eq!(q.finish(id, "w", &failed, 0.0).await.unwrap(), "queued");
        assert!(q.get(id).await.unwrap().unwrap().finished_at.is_none());
        q.claim("w", 60.0).await.unwrap().unwrap();
        assert_eq!(q.finish(id, "w", &failed, 0.0).await.unwrap(), "failed");
        let v = q.get(id).await.unwrap().unwrap();
        let started = v.started_at.clone().unwrap();
        let finished = v.finished_at.clone().expect("finished_at once failed");
        assert!(started >= first_start && finished >= started, "{v:?}");
        // The JSON view names them as the API documents.
        let j = serde_json::to_value(&v).unwrap();
        for k in ["created_at", "started_at", "finished_at"] {
            assert!(j[k].is_string(), "{j}");
        }
        assert_eq!(q.list().await.unwrap()[0], v);
    }

    #[tokio::test]
    async fn claims_in_order_and_never_twice() {
        let (_d, q) = queue().await;
        let a = q
            .enqueue("walter", &[1], &serde_json::json!({}), 3)
            .await
            .unwrap();
        let b = q
            .enqueue("ward", &[1, 2], &serde_json::json!({"rank": 3}), 3)
            .await
            .unwrap();
        let x = q.claim("w1", 60.0).await.unwrap().unwrap();
        let y = q.claim("w2", 60.0).await.unwrap().unwrap();
        assert_eq!((x.id, y.id), (a, b));
        assert!(q.claim("w3", 60.0).await.unwrap().is_none());
        assert!(q.heartbeat(a, "w1", 60.0).await.unwrap());
        assert!(!q.heartbeat(a, "w2", 60.0).await.unwrap());
        let st = q.finish(a, "w1", &Outcome::Done { model_id: 7 }, 0.0).await;
        // model 7 does not exist: the foreign key may refuse it; either way nothing half-written.
        if let Ok(s) = st {
            assert_eq!(s, "done");
        }
    }

    #[tokio::test]
    async fn retries_stop_at_the_limit_with_the_error_kept() {
        let (_d, q) = queue().await;
        let id = q
            .enqueue("walter", &[1], &serde_json::json!({}), 2)
            .await
            .unwrap();
        let j = q.claim("w", 60.0).await.unwrap().unwrap();
        let fail = Outcome::Failed {
            error: "boom 1".into(),
            retry: true,
        };
        assert_eq!(q.finish(j.id, "w", &fail, 0.0).await.unwrap(), "queued");
        let j = q.claim("w", 60.0).await.unwrap().unwrap();
        assert_eq!(j.attempts, 2);
        let fail = Outcome::Failed {
            error: "boom 2".into(),
            retry: true,
        };
        assert_eq!(q.finish(j.id, "w", &fail, 0.0).await.unwrap(), "failed");
        let v = q.get(id).await.unwrap().unwrap();
        assert_eq!(
            (v.state.as_str(), v.error.as_deref()),
            ("failed", Some("boom 2"))
        );
        assert!(q.claim("w", 60.0).await.unwrap().is_none());
    }

    #[tokio::test]
    async fn backoff_holds_a_job_back() {
        let (_d, q) = queue().await;
        q.enqueue("walter", &[1], &serde_json::json!({}), 5)
            .await
            .unwrap();
        let j = q.claim("w", 60.0).await.unwrap().unwrap();
        let fail = Outcome::Failed {
            error: "transient".into(),
            retry: true,
        };
        q.finish(j.id, "w", &fail, 3600.0).await.unwrap();
        assert!(q.claim("w", 60.0).await.unwrap().is_none());
    }

    #[tokio::test]
    async fn expired_leases_are_requeued() {
        let (_d, q) = queue().await;
        let id = q
            .enqueue("walter", &[1], &serde_json::json!({}), 3)
            .await
            .unwrap();
        q.claim("dead", 0.0).await.unwrap().unwrap();
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        assert_eq!(q.requeue_expired().await.unwrap(), 1);
        let v = q.get(id).await.unwrap().unwrap();
        assert_eq!(v.state, "queued");
        // The dead owner's late result is ignored.
        let j = q.claim("alive", 60.0).await.unwrap().unwrap();
        assert_eq!(
            q.finish(
                j.id,
                "dead",
                &Outcome::Failed {
                    error: "x".into(),
                    retry: false
                },
                0.0
            )
            .await
            .unwrap(),
            "lost"
        );
    }
}
