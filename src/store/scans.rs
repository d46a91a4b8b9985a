//! Scans, their runs and interruptions.
//!
//! The store keeps the run engine's state as text (the engine owns the meaning of each name);
//! the FIFO queue is simply the `queued` scans in id order.

use super::{notify::Topic, Store, StoreError};
use serde::{Deserialize, Serialize};
use sqlx::Row;

/// Where a scan's samples came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScanSource {
    Device,
    Import,
}

impl ScanSource {
    fn as_str(self) -> &'static str {
        match self {
            ScanSource::Device => "device",
            ScanSource::Import => "import",
        }
    }
}

/// What a new scan is made of.
#[derive(Clone, Debug)]
pub struct NewScan {
    pub material: String,
    pub source: ScanSource,
    /// The plan as JSON (see `acquisition::plan::ScanPlan::to_json`).
    pub plan_json: String,
    pub state: String,
    pub total_samples: u64,
    pub config_hash: Option<String>,
    pub operator: Option<String>,
    /// Simulator seed or other reproducibility key, if any.
    pub seed: Option<i64>,
    /// The instrument that measures the scan (`[device] instrument`); `None` for imports.
    pub instrument: Option<String>,
}

impl NewScan {
    /// A scan of `material` from `source` in `state`, with no configuration hash, operator,
    /// seed or instrument (an import, a benchmark's or a test's scan).
    pub fn plain(
        material: impl Into<String>,
        source: ScanSource,
        plan_json: impl Into<String>,
        state: &str,
        total_samples: u64,
    ) -> NewScan {
        NewScan {
            material: material.into(),
            source,
            plan_json: plan_json.into(),
            state: state.into(),
            total_samples,
            config_hash: None,
            operator: None,
            seed: None,
            instrument: None,
        }
    }
}

/// A stored scan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScanRecord {
    pub id: i64,
    pub material: String,
    pub source: String,
    pub plan_json: String,
    pub state: String,
    pub state_reason: Option<String>,
    pub total_samples: u64,
    pub done_samples: u64,
    pub goniod_version: String,
    pub git_hash: String,
    pub config_hash: Option<String>,
    pub device_json: Option<String>,
    pub device_firmware: Option<String>,
    pub operator: Option<String>,
    pub calibration_json: Option<String>,
    pub seed: Option<i64>,
    /// What the values are in: `1/sr`, or `relative units` for raw detector values kept on
    /// purpose (see migration 0006).
    pub units: String,
    /// An import's calibration (`formats::pabopto::calibration::Calibration` as JSON).
    pub import_calibration_json: Option<String>,
    /// An import's content hash (its samples as read).
    pub content_hash: Option<String>,
    /// The instrument that measured it (`None` for imports and older scans).
    pub instrument: Option<String>,
    pub created_at: String,
    pub started_at: Option<String>,
    pub finished_at: Option<String>,
}

/// One recorded interruption.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InterruptionRecord {
    pub id: i64,
    pub run_id: Option<i64>,
    pub kind: String,
    pub seg_index: Option<u32>,
    pub message: String,
    pub started_at: String,
    pub ended_at: Option<String>,
}

pub(crate) const SCAN_COLUMNS: &str =
    "s.id, m.name AS material, s.source, s.plan_json, s.state, s.state_reason,
    s.total_samples, s.done_samples, s.goniod_version, s.git_hash, s.config_hash, s.device_json,
    s.device_firmware, s.operator, s.calibration_json, s.seed, s.units,
    s.import_calibration_json, s.content_hash, s.instrument, s.created_at, s.started_at,
    s.finished_at";

pub(crate) fn scan_from_row(r: &sqlx::any::AnyRow) -> Result<ScanRecord, sqlx::Error> {
    Ok(ScanRecord {
        id: r.try_get("id")?,
        material: r.try_get("material")?,
        source: r.try_get("source")?,
        plan_json: r.try_get("plan_json")?,
        state: r.try_get("state")?,
        state_reason: r.try_get("state_reason")?,
        total_samples: r.try_get::<i64, _>("total_samples")?.max(0) as u64,
        done_samples: r.try_get::<i64, _>("done_samples")?.max(0) as u64,
        goniod_version: r.try_get("goniod_version")?,
        git_hash: r.try_get("git_hash")?,
        config_hash: r.try_get("config_hash")?,
        device_json: r.try_get("device_json")?,
        device_firmware: r.try_get("device_firmware")?,
        operator: r.try_get("operator")?,
        calibration_json: r.try_get("calibration_json")?,
        seed: r.try_get("seed")?,
        units: r.try_get("units")?,
        import_calibration_json: r.try_get("import_calibration_json")?,
        content_hash: r.try_get("content_hash")?,
        instrument: r.try_get("instrument")?,
        created_at: r.try_get("created_at")?,
        started_at: r.try_get("started_at")?,
        finished_at: r.try_get("finished_at")?,
    })
}

/// States in which a scan is over (no `finished_at` is set for the others).
const FINAL_STATES: [&str; 3] = ["done", "aborted", "failed"];

impl Store {
    /// Creates a scan (and its material if new), recording goniod's version and git hash.
    pub async fn create_scan(&self, new: &NewScan) -> Result<i64, StoreError> {
        let material = self.material_id(&new.material).await?;
        let mut tx = self.begin_write().await?;
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO scans (material_id, source, plan_json, state, total_samples, goniod_version,
                git_hash, config_hash, operator, seed, instrument)
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11) RETURNING id",
        )
        .bind(material)
        .bind(new.source.as_str())
        .bind(&new.plan_json)
        .bind(&new.state)
        .bind(new.total_samples as i64)
        .bind(crate::VERSION)
        .bind(crate::GIT_HASH)
        .bind(&new.config_hash)
        .bind(&new.operator)
        .bind(new.seed)
        .bind(&new.instrument)
        .fetch_one(&mut *tx)
        .await?;
        self.announce(&mut tx, Topic::Scan, id).await?;
        tx.commit().await?;
        Ok(id)
    }

    /// Records how an imported scan's values were calibrated and what its samples hash to.
    pub async fn set_scan_import(
        &self,
        id: i64,
        units: &str,
        calibration_json: &str,
        content_hash: &str,
    ) -> Result<(), StoreError> {
        let mut tx = self.begin_write().await?;
        let n = sqlx::query(self.sql(
            "UPDATE scans SET units = $1, import_calibration_json = $2, content_hash = $3,
                updated_at = {now}
             WHERE id = $4",
        ))
        .bind(units)
        .bind(calibration_json)
        .bind(content_hash)
        .bind(id)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        tx.commit().await?;
        if n == 0 {
            return Err(StoreError::NoScan(id));
        }
        Ok(())
    }

    /// The scans whose content hash is `hash`, oldest first.
    pub async fn scans_with_content(&self, hash: &str) -> Result<Vec<ScanRecord>, StoreError> {
        let sql = format!(
            "SELECT {SCAN_COLUMNS} FROM scans s JOIN materials m ON m.id = s.material_id
             WHERE s.content_hash = $1 ORDER BY s.id"
        );
        let rows = sqlx::query(sqlx::AssertSqlSafe(sql))
            .bind(hash)
            .fetch_all(&self.pool)
            .await?;
        Ok(rows
            .iter()
            .map(scan_from_row)
            .collect::<Result<Vec<_>, _>>()?)
    }

    /// The units of a data set made of `scans`: relative if any of them is.
    pub async fn units_of(&self, scans: &[i64]) -> Result<String, StoreError> {
        let mut units = crate::formats::pabopto::calibration::ABSOLUTE_UNITS.to_string();
        for &id in scans {
            let u: Option<String> = sqlx::query_scalar("SELECT units FROM scans WHERE id = $1")
                .bind(id)
                .fetch_optional(&self.pool)
                .await?;
            match u {
                None => return Err(StoreError::NoScan(id)),
                Some(u) if u != units => units = u,
                Some(_) => {}
            }
        }
        Ok(units)
    }

    /// Whether any of `scans` was imported from raw detector values (its import calibration
    /// is other than as-measured): the fits then weigh samples by the noise model.
    pub async fn any_raw_import(&self, scans: &[i64]) -> Result<bool, StoreError> {
        use crate::formats::pabopto::calibration::Calibration;
        for &id in scans {
            let c: Option<Option<String>> =
                sqlx::query_scalar("SELECT import_calibration_json FROM scans WHERE id = $1")
                    .bind(id)
                    .fetch_optional(&self.pool)
                    .await?;
            match c {
                None => return Err(StoreError::NoScan(id)),
                Some(Some(json)) => {
                    if serde_json::from_str::<Calibration>(&json)
                        .is_ok_and(|c| c != Calibration::AsMeasured)
                    {
                        return Ok(true);
                    }
                }
                Some(None) => {}
            }
        }
        Ok(false)
    }

    /// One scan.
    pub async fn scan(&self, id: i64) -> Result<ScanRecord, StoreError> {
        let sql = format!(
            "SELECT {SCAN_COLUMNS} FROM scans s JOIN materials m ON m.id = s.material_id WHERE s.id = $1"
        );
        let row = sqlx::query(sqlx::AssertSqlSafe(sql))
            .bind(id)
            .fetch_optional(&self.pool)
            .await?
            .ok_or(StoreError::NoScan(id))?;
        Ok(scan_from_row(&row)?)
    }

    /// Scans whose state is one of `states`, oldest first (the FIFO order of the queue).
    pub async fn scans_in_states(&self, states: &[&str]) -> Result<Vec<ScanRecord>, StoreError> {
        self.scans_in_states_of(states, None).await
    }

    /// As [`Store::scans_in_states`], of one instrument's scans when `instrument` names one: on
    /// PostgreSQL exactly its own, on SQLite (one owner per file) also those that name none.
    pub async fn scans_in_states_of(
        &self,
        states: &[&str],
        instrument: Option<&str>,
    ) -> Result<Vec<ScanRecord>, StoreError> {
        if states.is_empty() {
            return Ok(Vec::new());
        }
        let marks: Vec<String> = (1..=states.len()).map(|i| format!("${i}")).collect();
        let mine = match (instrument, self.backend) {
            (None, _) => String::new(),
            (Some(_), super::Backend::Sqlite) => format!(
                " AND (s.instrument = ${} OR s.instrument IS NULL)",
                states.len() + 1
            ),
            (Some(_), super::Backend::Postgres) => {
                format!(" AND s.instrument = ${}", states.len() + 1)
            }
        };
        let sql = format!(
            "SELECT {SCAN_COLUMNS} FROM scans s JOIN materials m ON m.id = s.material_id
             WHERE s.state IN ({}){mine} ORDER BY s.id",
            marks.join(", ")
        );
        let mut q = sqlx::query(sqlx::AssertSqlSafe(sql));
        for st in states {
            q = q.bind(*st);
        }
        if let Some(name) = instrument {
            q = q.bind(name);
        }
        let rows = q.fetch_all(&self.pool).await?;
        Ok(rows
            .iter()
            .map(scan_from_row)
            .collect::<Result<Vec<_>, _>>()?)
    }

    /// All scans, oldest first.
    pub async fn scans(&self) -> Result<Vec<ScanRecord>, StoreError> {
        let sql = format!(
            "SELECT {SCAN_COLUMNS} FROM scans s JOIN materials m ON m.id = s.material_id ORDER BY s.id"
        );
        let rows = sqlx::query(sqlx::AssertSqlSafe(sql))
            .fetch_all(&self.pool)
            .await?;
        Ok(rows
            .iter()
            .map(scan_from_row)
            .collect::<Result<Vec<_>, _>>()?)
    }

    /// Sets a scan's state (and why). Entering `running` stamps `started_at` the first time;
    /// entering a final state stamps `finished_at`.
    pub async fn set_scan_state(
        &self,
        id: i64,
        state: &str,
        reason: Option<&str>,
    ) -> Result<(), StoreError> {
        let finished = FINAL_STATES.contains(&state);
        let mut tx = self.begin_write().await?;
        let n = sqlx::query(self.sql("UPDATE scans SET state = $1, state_reason = $2,
                started_at = CASE WHEN $3 = 'running' THEN COALESCE(started_at, {now}) ELSE started_at END,
                finished_at = CASE WHEN $4 THEN {now} ELSE NULL END,
                updated_at = {now}
             WHERE id = $5"))
        .bind(state)
        .bind(reason)
        .bind(state)
        .bind(finished)
        .bind(id)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if n > 0 {
            self.announce(&mut tx, Topic::Scan, id).await?;
        }
        tx.commit().await?;
        if n == 0 {
            return Err(StoreError::NoScan(id));
        }
        Ok(())
    }

    /// Records the device identity, firmware and calibration a run uses.
    pub async fn set_scan_device(
        &self,
        id: i64,
        device_json: &str,
        firmware: &str,
        calibration_json: &str,
    ) -> Result<(), StoreError> {
        let mut tx = self.begin_write().await?;
        sqlx::query(self.sql(
            "UPDATE scans SET device_json = $1, device_firmware = $2, calibration_json = $3,
                updated_at = {now} WHERE id = $4",
        ))
        .bind(device_json)
        .bind(firmware)
        .bind(calibration_json)
        .bind(id)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(())
    }

    /// Replaces the plan JSON and sample total of a scan that has no samples yet (it was
    /// laid out on a model the device it finally runs on does not share).
    pub async fn set_scan_plan(
        &self,
        id: i64,
        plan_json: &str,
        total_samples: u64,
    ) -> Result<(), StoreError> {
        let mut tx = self.begin_write().await?;
        sqlx::query(self.sql(
            "UPDATE scans SET plan_json = $1, total_samples = $2,
                updated_at = {now}
             WHERE id = $3 AND done_samples = 0",
        ))
        .bind(plan_json)
        .bind(total_samples as i64)
        .bind(id)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(())
    }

    /// Opens a run of a scan (first start, resume after a crash, continue after an abort).
    pub async fn start_run(
        &self,
        scan: i64,
        reason: &str,
        device_json: Option<&str>,
    ) -> Result<i64, StoreError> {
        self.start_run_by(scan, reason, device_json, None).await
    }

    /// [`Store::start_run`] recording the operator too.
    pub async fn start_run_by(
        &self,
        scan: i64,
        reason: &str,
        device_json: Option<&str>,
        operator: Option<&str>,
    ) -> Result<i64, StoreError> {
        let mut tx = self.begin_write().await?;
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO runs (scan_id, reason, device_json, operator) VALUES ($1, $2, $3, $4) RETURNING id",
        )
        .bind(scan)
        .bind(reason)
        .bind(device_json)
        .bind(operator)
        .fetch_one(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(id)
    }

    /// Closes a run with the state it ended in.
    pub async fn end_run(
        &self,
        run: i64,
        end_state: &str,
        reason: Option<&str>,
    ) -> Result<(), StoreError> {
        let mut tx = self.begin_write().await?;
        sqlx::query(self.sql(
            "UPDATE runs SET ended_at = {now}, end_state = $1, end_reason = $2
             WHERE id = $3",
        ))
        .bind(end_state)
        .bind(reason)
        .bind(run)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(())
    }

    /// Runs of a scan as (id, reason, end_state), oldest first.
    pub async fn runs(&self, scan: i64) -> Result<Vec<(i64, String, Option<String>)>, StoreError> {
        let rows =
            sqlx::query("SELECT id, reason, end_state FROM runs WHERE scan_id = $1 ORDER BY id")
                .bind(scan)
                .fetch_all(&self.pool)
                .await?;
        rows.iter()
            .map(|r| {
                Ok((
                    r.try_get("id")?,
                    r.try_get("reason")?,
                    r.try_get("end_state")?,
                ))
            })
            .collect::<Result<Vec<_>, sqlx::Error>>()
            .map_err(StoreError::from)
    }

    /// Records the start of an interruption; returns its id for [`Store::end_interruption`].
    pub async fn begin_interruption(
        &self,
        scan: i64,
        run: Option<i64>,
        kind: &str,
        seg_index: Option<u32>,
        message: &str,
    ) -> Result<i64, StoreError> {
        let mut tx = self.begin_write().await?;
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO interruptions (scan_id, run_id, kind, seg_index, message)
             VALUES ($1, $2, $3, $4, $5) RETURNING id",
        )
        .bind(scan)
        .bind(run)
        .bind(kind)
        .bind(seg_index.map(i64::from))
        .bind(message)
        .fetch_one(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(id)
    }

    /// Marks an interruption as over.
    pub async fn end_interruption(&self, id: i64) -> Result<(), StoreError> {
        let mut tx = self.begin_write().await?;
        sqlx::query(self.sql("UPDATE interruptions SET ended_at = {now} WHERE id = $1"))
            .bind(id)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(())
    }

    /// Ends every interruption of `scan` still open: the scan is running again, so whatever
    /// held it (a pause, a restart, a shutdown) is over.
    pub async fn end_open_interruptions(&self, scan: i64) -> Result<u64, StoreError> {
        let mut tx = self.begin_write().await?;
        let n = sqlx::query(self.sql(
            "UPDATE interruptions SET ended_at = {now}
             WHERE scan_id = $1 AND ended_at IS NULL",
        ))
        .bind(scan)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        tx.commit().await?;
        Ok(n)
    }

    /// Records an interruption that is already over: it began `lasted_s` seconds ago and ends
    /// now. Used for a storage outage, which could not be written while it lasted.
    pub async fn record_past_interruption(
        &self,
        scan: i64,
        run: Option<i64>,
        kind: &str,
        seg_index: Option<u32>,
        message: &str,
        lasted_s: f64,
    ) -> Result<i64, StoreError> {
        let ago = -lasted_s.max(0.0);
        let mut tx = self.begin_write().await?;
        let id: i64 = sqlx::query_scalar(self.sql("INSERT INTO interruptions (scan_id, run_id, kind, seg_index, message, started_at, ended_at)
             VALUES ($1, $2, $3, $4, $5, {after:$6},
                     {now}) RETURNING id"))
        .bind(scan)
        .bind(run)
        .bind(kind)
        .bind(seg_index.map(i64::from))
        .bind(message)
        .bind(ago)
        .fetch_one(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(id)
    }

    /// Interruptions of a scan, oldest first.
    pub async fn interruptions(&self, scan: i64) -> Result<Vec<InterruptionRecord>, StoreError> {
        let rows = sqlx::query(
            "SELECT id, run_id, kind, seg_index, message, started_at, ended_at
             FROM interruptions WHERE scan_id = $1 ORDER BY id",
        )
        .bind(scan)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok(InterruptionRecord {
                    id: r.try_get("id")?,
                    run_id: r.try_get("run_id")?,
                    kind: r.try_get("kind")?,
                    seg_index: r
                        .try_get::<Option<i64>, _>("seg_index")?
                        .map(|v| v.max(0) as u32),
                    message: r.try_get("message")?,
                    started_at: r.try_get("started_at")?,
                    ended_at: r.try_get("ended_at")?,
                })
            })
            .collect::<Result<Vec<_>, sqlx::Error>>()
            .map_err(StoreError::from)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn new_scan(state: &str) -> NewScan {
        NewScan {
            material: "paper".into(),
            source: ScanSource::Device,
            plan_json: "{}".into(),
            state: state.into(),
            total_samples: 10,
            config_hash: Some("abc".into()),
            operator: Some("op".into()),
            seed: Some(7),
            instrument: None,
        }
    }

    #[tokio::test]
    async fn scan_lifecycle_and_queue_order() {
        for t in crate::store::testing::test_stores("scan_lifecycle_and_queue_order").await {
            let s = t.store.clone();
            let a = s.create_scan(&new_scan("queued")).await.unwrap();
            let b = s.create_scan(&new_scan("queued")).await.unwrap();
            let c = s.create_scan(&new_scan("done")).await.unwrap();
            let q = s.scans_in_states(&["queued"]).await.unwrap();
            assert_eq!(q.iter().map(|r| r.id).collect::<Vec<_>>(), vec![a, b]);
            s.set_scan_state(a, "running", None).await.unwrap();
            let r = s.scan(a).await.unwrap();
            assert!(r.started_at.is_some() && r.finished_at.is_none());
            assert_eq!(r.goniod_version, crate::VERSION);
            assert_eq!(r.git_hash, crate::GIT_HASH);
            s.set_scan_state(a, "aborted", Some("operator"))
                .await
                .unwrap();
            let r = s.scan(a).await.unwrap();
            assert_eq!(r.state_reason.as_deref(), Some("operator"));
            assert!(r.finished_at.is_some());
            assert!(matches!(s.scan(c + 100).await, Err(StoreError::NoScan(_))));
            let run = s.start_run(a, "start", None).await.unwrap();
            let i = s
                .begin_interruption(a, Some(run), "lamp_drift", Some(3), "lamp 5% low")
                .await
                .unwrap();
            s.end_interruption(i).await.unwrap();
            s.end_run(run, "aborted", Some("operator")).await.unwrap();
            let is = s.interruptions(a).await.unwrap();
            assert_eq!(is.len(), 1);
            assert_eq!(is[0].seg_index, Some(3));
            assert!(is[0].ended_at.is_some());
            assert_eq!(s.runs(a).await.unwrap()[0].2.as_deref(), Some("aborted"));
        }
    }
}
