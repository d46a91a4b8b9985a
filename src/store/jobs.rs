//! Jobs: the `jobs` table behind the job queue (`jobs/queue.rs` says how claims, leases and
//! retries behave).
//!
//! Every claim, heartbeat and finish runs in a write transaction (`BEGIN IMMEDIATE` on SQLite;
//! on PostgreSQL the claim skips rows other workers have locked and the finish locks its row),
//! so two workers, in two processes or on two hosts, never take the same job. Each claim
//! raises the job's fencing token, and a result is recorded only under the token that claimed
//! it: a worker that lost its lease and comes back late cannot overwrite the new holder's
//! result or leave a second model.

use super::{notify, Store, StoreError};
use serde::{Deserialize, Serialize};
use sqlx::Row;

/// A job as a worker holds it (the claim's result).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JobRecord {
    pub id: i64,
    pub kind: String,
    pub scan_ids: Vec<i64>,
    pub options_json: String,
    pub state: String,
    pub lease_owner: Option<String>,
    /// The claim's fencing token: the job's `lease_token` when this claim took it. Heartbeats
    /// and the result count only while it is still the job's (a later claim raises it).
    pub lease_token: i64,
    pub attempts: i64,
    pub last_error: Option<String>,
    pub progress_json: Option<String>,
    pub model_id: Option<i64>,
}

/// Outcome of a job run, as the queue records it.
#[derive(Clone, Debug, PartialEq)]
pub enum JobOutcome {
    /// Done; its model is already stored.
    Done {
        model_id: i64,
    },
    /// Done; the model is stored in the same transaction that ends the job, and only if the
    /// lease still holds, so a worker that lost its lease leaves no model behind.
    Produced(Box<super::NewModel>),
    Failed {
        error: String,
        retry: bool,
    },
}

/// What a running job is doing, as its worker last recorded it (the `progress_json` column).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct JobStage {
    /// The stage: `preparing`, `fitting`, `tree` (walter); `lobes`, `transport`, `tree`
    /// (ward); the comparison's own steps, one per candidate (`building ward-tt3-g4`, compare).
    pub name: String,
    /// Where in the stage, when it counts something (`3 of 8 incidences`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
    /// Seconds spent in this stage so far; the worker refreshes it every few seconds.
    pub seconds: f64,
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
    /// The stage a running job is in (a failed one: the stage it failed in); null while
    /// queued and once done.
    pub stage: Option<JobStage>,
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

fn view_from_row(r: &sqlx::any::AnyRow) -> Result<JobView, sqlx::Error> {
    let ids: String = r.try_get("scan_ids_json")?;
    let opts: String = r.try_get("options_json")?;
    let state: String = r.try_get("state")?;
    Ok(JobView {
        id: r.try_get("id")?,
        kind: r.try_get("kind")?,
        scans: serde_json::from_str(&ids).unwrap_or_default(),
        state: state.clone(),
        progress: r.try_get("progress")?,
        stage: match state.as_str() {
            "running" | "failed" => r
                .try_get::<Option<String>, _>("progress_json")?
                .and_then(|t| serde_json::from_str(&t).ok()),
            _ => None,
        },
        attempts: r.try_get("attempts")?,
        error: r.try_get("last_error")?,
        model: r.try_get("model_id")?,
        options: serde_json::from_str(&opts).unwrap_or(serde_json::Value::Null),
        created_at: r.try_get("created_at")?,
        started_at: r.try_get("started_at")?,
        finished_at: r.try_get("finished_at")?,
    })
}

fn record_from_row(r: &sqlx::any::AnyRow) -> Result<JobRecord, sqlx::Error> {
    let v = view_from_row(r)?;
    Ok(JobRecord {
        id: v.id,
        kind: v.kind,
        scan_ids: v.scans,
        options_json: v.options.to_string(),
        state: v.state,
        lease_owner: r.try_get("lease_owner")?,
        lease_token: r.try_get("lease_token")?,
        attempts: v.attempts,
        last_error: v.error,
        progress_json: r.try_get("progress_json")?,
        model_id: v.model,
    })
}

/// The columns of `jobs` the views read (PostgreSQL's `RETURNING *` would do, but naming them
/// keeps both databases' rows alike).
const JOB_COLUMNS: &str = "id, kind, scan_ids_json, options_json, state, lease_owner, lease_token,
    attempts, last_error, progress_json, progress, model_id, created_at, started_at, finished_at";

impl Store {
    /// Adds a job; returns its id.
    pub async fn enqueue_job(
        &self,
        kind: &str,
        scans: &[i64],
        options: &serde_json::Value,
        max_attempts: i64,
    ) -> Result<i64, StoreError> {
        let ids = serde_json::to_string(scans).unwrap_or_else(|_| "[]".into());
        let mut tx = self.begin_write().await?;
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO jobs (kind, scan_ids_json, options_json, max_attempts) VALUES ($1, $2, $3, $4) RETURNING id",
        )
        .bind(kind)
        .bind(ids)
        .bind(options.to_string())
        .bind(max_attempts.max(1))
        .fetch_one(&mut *tx)
        .await?;
        self.announce(&mut tx, notify::Topic::Job, id).await?;
        tx.commit().await?;
        Ok(id)
    }

    /// Claims the oldest claimable job for `owner` with a lease of `lease_s` seconds: a queued
    /// job past its backoff, or a running one whose lease has expired. `kinds` limits the claim
    /// to those job kinds (empty: any). On PostgreSQL a row another worker is claiming is
    /// skipped, not waited for; on SQLite the write transaction serialises claims.
    pub async fn claim_job(
        &self,
        owner: &str,
        lease_s: f64,
        kinds: &[String],
    ) -> Result<Option<JobRecord>, StoreError> {
        let kind_filter = if kinds.is_empty() {
            String::new()
        } else {
            let marks: Vec<String> = (0..kinds.len()).map(|i| format!("${}", i + 3)).collect();
            format!(" AND kind IN ({})", marks.join(", "))
        };
        let sql = format!(
            "UPDATE jobs SET state = 'running', lease_owner = $1, attempts = attempts + 1,
                 lease_token = lease_token + 1, lease_expires_at = {after}, updated_at = {now}
             WHERE id = (SELECT id FROM jobs
                 WHERE ((state = 'queued' AND (not_before IS NULL OR not_before <= {now}))
                    OR (state = 'running' AND lease_expires_at < {now})){kind_filter}
                 ORDER BY id LIMIT 1 {skip})
             RETURNING {JOB_COLUMNS}",
            after = "{after:$2}",
            now = "{now}",
            skip = "{skip_locked}",
        );
        let sql = self.backend.sql_owned(sql);
        let mut tx = self.begin_write().await?;
        let mut q = sqlx::query(sqlx::AssertSqlSafe(sql))
            .bind(owner)
            .bind(lease_s);
        for k in kinds {
            q = q.bind(k.as_str());
        }
        let row = q.fetch_optional(&mut *tx).await?;
        let rec = row.as_ref().map(record_from_row).transpose()?;
        if let Some(r) = &rec {
            self.announce(&mut tx, notify::Topic::Job, r.id).await?;
        }
        tx.commit().await?;
        Ok(rec)
    }

    /// Renews a lease; false if the job is no longer ours (it expired and was taken over).
    pub async fn heartbeat_job(
        &self,
        id: i64,
        owner: &str,
        token: i64,
        lease_s: f64,
    ) -> Result<bool, StoreError> {
        let mut tx = self.begin_write().await?;
        let n = sqlx::query(self.sql(
            "UPDATE jobs SET lease_expires_at = {after:$1}, updated_at = {now}
             WHERE id = $2 AND lease_owner = $3 AND lease_token = $4 AND state = 'running'",
        ))
        .bind(lease_s)
        .bind(id)
        .bind(owner)
        .bind(token)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        tx.commit().await?;
        Ok(n == 1)
    }

    /// Records progress (0..1) and the stage of a job we hold (`progress_json`).
    pub async fn set_job_stage(
        &self,
        id: i64,
        owner: &str,
        progress: f64,
        stage: &JobStage,
    ) -> Result<(), StoreError> {
        let p = if progress.is_finite() {
            progress.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let json = serde_json::to_string(stage).unwrap_or_default();
        let mut tx = self.begin_write().await?;
        let n = sqlx::query(
            "UPDATE jobs SET progress = $1, progress_json = $2 WHERE id = $3 AND lease_owner = $4",
        )
        .bind(p)
        .bind(json)
        .bind(id)
        .bind(owner)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if n > 0 {
            self.announce(&mut tx, notify::Topic::Job, id).await?;
        }
        tx.commit().await?;
        Ok(())
    }

    /// Ends a run of a job held by `owner` under fencing token `token`. A retryable failure
    /// below the attempt limit goes back to the queue after `backoff_s * 2^(attempts-1)`
    /// seconds; otherwise the job ends `failed`. A result from a lease that no longer holds
    /// (expired and taken over, or already finished) changes nothing: returns `lost`.
    /// Returns the job's new state.
    pub async fn finish_job(
        &self,
        id: i64,
        owner: &str,
        token: i64,
        outcome: &JobOutcome,
        backoff_s: f64,
    ) -> Result<String, StoreError> {
        let mut tx = self.begin_write().await?;
        // The row lock (PostgreSQL) holds off a concurrent claim until this transaction ends.
        let lock = match self.backend {
            super::Backend::Sqlite => "",
            super::Backend::Postgres => " FOR UPDATE",
        };
        let sql = format!(
            "SELECT attempts, max_attempts, lease_owner, lease_token, state FROM jobs WHERE id = $1{lock}"
        );
        let row = sqlx::query(sqlx::AssertSqlSafe(sql))
            .bind(id)
            .fetch_optional(&mut *tx)
            .await?;
        let Some(row) = row else {
            tx.rollback().await?;
            return Ok("missing".into());
        };
        let lease_owner: Option<String> = row.try_get("lease_owner")?;
        let held: i64 = row.try_get("lease_token")?;
        let state: String = row.try_get("state")?;
        if lease_owner.as_deref() != Some(owner) || held != token || state != "running" {
            // The lease expired and another worker holds (or finished) the job: its result wins.
            tx.rollback().await?;
            return Ok("lost".into());
        }
        let attempts: i64 = row.try_get("attempts")?;
        let max_attempts: i64 = row.try_get("max_attempts")?;
        let done = |model_id: i64| {
            sqlx::query(self.sql(
                "UPDATE jobs SET state = 'done', model_id = $1, progress = 1, last_error = NULL,
                     lease_owner = NULL, lease_expires_at = NULL, updated_at = {now}
                 WHERE id = $2",
            ))
            .bind(model_id)
            .bind(id)
        };
        let state = match outcome {
            JobOutcome::Done { model_id } => {
                done(*model_id).execute(&mut *tx).await?;
                "done"
            }
            JobOutcome::Produced(model) => {
                let model_id = super::models::insert_model_in(&mut tx, model).await?;
                done(model_id).execute(&mut *tx).await?;
                "done"
            }
            JobOutcome::Failed { error, retry } if *retry && attempts < max_attempts => {
                let delay = backoff_s * 2f64.powi((attempts - 1).clamp(0, 20) as i32);
                sqlx::query(self.sql(
                    "UPDATE jobs SET state = 'queued', last_error = $1, lease_owner = NULL,
                         lease_expires_at = NULL, not_before = {after:$2}, updated_at = {now}
                     WHERE id = $3",
                ))
                .bind(error)
                .bind(delay)
                .bind(id)
                .execute(&mut *tx)
                .await?;
                "queued"
            }
            JobOutcome::Failed { error, .. } => {
                sqlx::query(self.sql(
                    "UPDATE jobs SET state = 'failed', last_error = $1, lease_owner = NULL,
                         lease_expires_at = NULL, updated_at = {now}
                     WHERE id = $2",
                ))
                .bind(error)
                .bind(id)
                .execute(&mut *tx)
                .await?;
                "failed"
            }
        };
        self.announce(&mut tx, notify::Topic::Job, id).await?;
        tx.commit().await?;
        Ok(state.to_string())
    }

    /// Puts a job `owner` holds back in the queue without counting the attempt.
    pub async fn release_job(&self, id: i64, owner: &str, token: i64) -> Result<(), StoreError> {
        let mut tx = self.begin_write().await?;
        let n = sqlx::query(
            "UPDATE jobs SET state = 'queued', lease_owner = NULL, lease_expires_at = NULL,
             attempts = CASE WHEN attempts > 0 THEN attempts - 1 ELSE 0 END
             WHERE id = $1 AND lease_owner = $2 AND lease_token = $3 AND state = 'running'",
        )
        .bind(id)
        .bind(owner)
        .bind(token)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if n > 0 {
            self.announce(&mut tx, notify::Topic::Job, id).await?;
        }
        tx.commit().await?;
        Ok(())
    }

    /// At start-up: jobs whose lease expired while no worker was running go back to the queue
    /// (their attempt still counts). Returns how many.
    pub async fn requeue_expired_jobs(&self) -> Result<u64, StoreError> {
        let mut tx = self.begin_write().await?;
        let n = sqlx::query(self.sql(
            "UPDATE jobs SET state = 'queued', lease_owner = NULL, lease_expires_at = NULL,
                 last_error = COALESCE(last_error, 'lease expired: the worker stopped mid-job'),
                 updated_at = {now}
             WHERE state = 'running' AND lease_expires_at < {now}",
        ))
        .execute(&mut *tx)
        .await?
        .rows_affected();
        tx.commit().await?;
        Ok(n)
    }

    /// One job as the API shows it.
    pub async fn job(&self, id: i64) -> Result<Option<JobView>, StoreError> {
        let row = sqlx::query("SELECT * FROM jobs WHERE id = $1")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        Ok(row.as_ref().map(view_from_row).transpose()?)
    }

    /// Every job, oldest first.
    pub async fn jobs(&self) -> Result<Vec<JobView>, StoreError> {
        let rows = sqlx::query("SELECT * FROM jobs ORDER BY id")
            .fetch_all(&self.pool)
            .await?;
        Ok(rows.iter().map(view_from_row).collect::<Result<_, _>>()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::NewModel;

    #[tokio::test]
    async fn jobs_lease_once_and_models_keep_provenance() {
        for t in
            crate::store::testing::test_stores("jobs_lease_once_and_models_keep_provenan").await
        {
            let s = t.store.clone();
            let j1 = s
                .enqueue_job("fit-walter", &[1, 2], &serde_json::json!({}), 3)
                .await
                .unwrap();
            let j2 = s
                .enqueue_job("fit-ward", &[3], &serde_json::json!({}), 3)
                .await
                .unwrap();
            let a = s.claim_job("w1", 60.0, &[]).await.unwrap().unwrap();
            let b = s.claim_job("w2", 60.0, &[]).await.unwrap().unwrap();
            assert_eq!((a.id, b.id), (j1, j2));
            assert_eq!(a.scan_ids, vec![1, 2]);
            assert!(s.claim_job("w3", 60.0, &[]).await.unwrap().is_none());
            let m = s
                .insert_model(&NewModel {
                    kind: "walter".into(),
                    scan_ids: vec![1, 2],
                    xml: Some(b"<x/>".to_vec()),
                    ..Default::default()
                })
                .await
                .unwrap();
            s.finish_job(
                j1,
                "w1",
                a.lease_token,
                &JobOutcome::Done { model_id: m },
                0.0,
            )
            .await
            .unwrap();
            let j = s.job(j1).await.unwrap().unwrap();
            assert_eq!((j.state.as_str(), j.model), ("done", Some(m)));
            let rec = s.model(m).await.unwrap().unwrap();
            assert_eq!(rec.bytes, Some(4));
            assert_eq!(rec.git_hash, crate::GIT_HASH);
            assert_eq!(s.model_xml(m).await.unwrap().unwrap(), b"<x/>");
        }
    }
}
