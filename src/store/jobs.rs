//! Jobs and models: the tables the fit workers and the API (later issues) build on.
//!
//! Only the primitives live here: enqueue, lease the oldest queued job (atomically, so two
//! workers never take the same one), finish, and store a model with its provenance.

use super::{Store, StoreError, BEGIN_IMMEDIATE};
use serde::{Deserialize, Serialize};
use sqlx::Row;

/// A stored job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JobRecord {
    pub id: i64,
    pub kind: String,
    pub scan_ids: Vec<i64>,
    pub options_json: String,
    pub state: String,
    pub lease_owner: Option<String>,
    pub attempts: i64,
    pub last_error: Option<String>,
    pub progress_json: Option<String>,
    pub model_id: Option<i64>,
}

/// A model to store.
#[derive(Clone, Debug, Default)]
pub struct NewModel {
    pub kind: String,
    pub scan_ids: Vec<i64>,
    pub params_json: Option<String>,
    pub summary_json: Option<String>,
    pub xml: Option<Vec<u8>>,
    pub metrics_json: Option<String>,
    pub seconds: Option<f64>,
    pub config_hash: Option<String>,
    /// What the model's values are in (`1/sr` when `None`; `relative units` for a model of
    /// relatively calibrated scans).
    pub units: Option<String>,
}

/// A stored model (without its XML).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelRecord {
    pub id: i64,
    pub kind: String,
    pub scan_ids: Vec<i64>,
    pub params_json: Option<String>,
    pub bytes: Option<i64>,
    pub seconds: Option<f64>,
    pub goniod_version: String,
    pub git_hash: String,
    /// `1/sr` or `relative units`.
    pub units: String,
}

fn job_from_row(r: &sqlx::sqlite::SqliteRow) -> Result<JobRecord, sqlx::Error> {
    let ids: String = r.try_get("scan_ids_json")?;
    Ok(JobRecord {
        id: r.try_get("id")?,
        kind: r.try_get("kind")?,
        scan_ids: serde_json::from_str(&ids).unwrap_or_default(),
        options_json: r.try_get("options_json")?,
        state: r.try_get("state")?,
        lease_owner: r.try_get("lease_owner")?,
        attempts: r.try_get("attempts")?,
        last_error: r.try_get("last_error")?,
        progress_json: r.try_get("progress_json")?,
        model_id: r.try_get("model_id")?,
    })
}

impl Store {
    /// Queues a job.
    pub async fn enqueue_job(
        &self,
        kind: &str,
        scan_ids: &[i64],
        options_json: &str,
    ) -> Result<i64, StoreError> {
        let ids = serde_json::to_string(scan_ids).unwrap_or_else(|_| "[]".into());
        let mut tx = self.pool.begin_with(BEGIN_IMMEDIATE).await?;
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO jobs (kind, scan_ids_json, options_json) VALUES (?, ?, ?) RETURNING id",
        )
        .bind(kind)
        .bind(ids)
        .bind(options_json)
        .fetch_one(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(id)
    }

    /// Leases the oldest job that is queued or whose lease has expired, for `lease_s` seconds.
    pub async fn lease_job(
        &self,
        owner: &str,
        lease_s: f64,
    ) -> Result<Option<JobRecord>, StoreError> {
        let mut tx = self.pool.begin_with(BEGIN_IMMEDIATE).await?;
        let row = sqlx::query(
            "UPDATE jobs SET state = 'running', lease_owner = ?, attempts = attempts + 1,
                lease_expires_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now', printf('+%f seconds', ?)),
                updated_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now')
             WHERE id = (SELECT id FROM jobs WHERE state = 'queued'
                 OR (state = 'running' AND lease_expires_at < strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
                 ORDER BY id LIMIT 1)
             RETURNING *",
        )
        .bind(owner)
        .bind(lease_s)
        .fetch_optional(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(row.as_ref().map(job_from_row).transpose()?)
    }

    /// Ends a job as `done` (with its model) or `failed` (with the error).
    pub async fn finish_job(
        &self,
        id: i64,
        state: &str,
        model_id: Option<i64>,
        error: Option<&str>,
    ) -> Result<(), StoreError> {
        let mut tx = self.pool.begin_with(BEGIN_IMMEDIATE).await?;
        sqlx::query(
            "UPDATE jobs SET state = ?, model_id = ?, last_error = ?, lease_owner = NULL,
                lease_expires_at = NULL, updated_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now') WHERE id = ?",
        )
        .bind(state)
        .bind(model_id)
        .bind(error)
        .bind(id)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(())
    }

    /// One job.
    pub async fn job(&self, id: i64) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query("SELECT * FROM jobs WHERE id = ?")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        Ok(row.as_ref().map(job_from_row).transpose()?)
    }

    /// Stores a model, stamping goniod's version and git hash.
    pub async fn insert_model(&self, m: &NewModel) -> Result<i64, StoreError> {
        let ids = serde_json::to_string(&m.scan_ids).unwrap_or_else(|_| "[]".into());
        let bytes = m.xml.as_ref().map(|x| x.len() as i64);
        let mut tx = self.pool.begin_with(BEGIN_IMMEDIATE).await?;
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO models (kind, scan_ids_json, params_json, summary_json, xml, metrics_json,
                bytes, seconds, goniod_version, git_hash, config_hash, units)
             VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, COALESCE(?, '1/sr')) RETURNING id",
        )
        .bind(&m.kind)
        .bind(ids)
        .bind(&m.params_json)
        .bind(&m.summary_json)
        .bind(&m.xml)
        .bind(&m.metrics_json)
        .bind(bytes)
        .bind(m.seconds)
        .bind(crate::VERSION)
        .bind(crate::GIT_HASH)
        .bind(&m.config_hash)
        .bind(&m.units)
        .fetch_one(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(id)
    }

    /// One model's record.
    pub async fn model(&self, id: i64) -> Result<Option<ModelRecord>, StoreError> {
        let row = sqlx::query(
            "SELECT id, kind, scan_ids_json, params_json, bytes, seconds, goniod_version, git_hash,
                units
             FROM models WHERE id = ?",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        let Some(r) = row else { return Ok(None) };
        let ids: String = r.try_get("scan_ids_json")?;
        Ok(Some(ModelRecord {
            id: r.try_get("id")?,
            kind: r.try_get("kind")?,
            scan_ids: serde_json::from_str(&ids).unwrap_or_default(),
            params_json: r.try_get("params_json")?,
            bytes: r.try_get("bytes")?,
            seconds: r.try_get("seconds")?,
            goniod_version: r.try_get("goniod_version")?,
            git_hash: r.try_get("git_hash")?,
            units: r.try_get("units")?,
        }))
    }

    /// A model's XML, if it has one.
    pub async fn model_xml(&self, id: i64) -> Result<Option<Vec<u8>>, StoreError> {
        let x: Option<Option<Vec<u8>>> = sqlx::query_scalar("SELECT xml FROM models WHERE id = ?")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        Ok(x.flatten())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn jobs_lease_once_and_models_keep_provenance() {
        let dir = tempfile::tempdir().unwrap();
        let s = Store::open(dir.path().join("g.db")).await.unwrap();
        let j1 = s.enqueue_job("fit-walter", &[1, 2], "{}").await.unwrap();
        let j2 = s.enqueue_job("fit-ward", &[3], "{}").await.unwrap();
        let a = s.lease_job("w1", 60.0).await.unwrap().unwrap();
        let b = s.lease_job("w2", 60.0).await.unwrap().unwrap();
        assert_eq!((a.id, b.id), (j1, j2));
        assert_eq!(a.scan_ids, vec![1, 2]);
        assert!(s.lease_job("w3", 60.0).await.unwrap().is_none());
        let m = s
            .insert_model(&NewModel {
                kind: "walter".into(),
                scan_ids: vec![1, 2],
                xml: Some(b"<x/>".to_vec()),
                ..Default::default()
            })
            .await
            .unwrap();
        s.finish_job(j1, "done", Some(m), None).await.unwrap();
        let j = s.job(j1).await.unwrap().unwrap();
        assert_eq!((j.state.as_str(), j.model_id), ("done", Some(m)));
        let rec = s.model(m).await.unwrap().unwrap();
        assert_eq!(rec.bytes, Some(4));
        assert_eq!(rec.git_hash, crate::GIT_HASH);
        assert_eq!(s.model_xml(m).await.unwrap().unwrap(), b"<x/>");
    }
}
