//! Models: the `models` table the fit workers write (parameters, summary, metrics, XML and
//! provenance) and the report files of compare jobs (`report_files`).

use super::{Store, StoreError};
use serde::{Deserialize, Serialize};
use sqlx::AnyConnection;
use sqlx::Row;
use utoipa::ToSchema;

/// A model to store.
#[derive(Clone, Debug, Default, PartialEq)]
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

/// A model as the API shows it.
#[derive(Debug, Serialize, ToSchema)]
pub struct ModelView {
    pub id: i64,
    /// `walter` or `ward`.
    pub kind: String,
    /// Walter: the PARAMS.json object.
    #[schema(value_type = Object)]
    pub parameters: Option<serde_json::Value>,
    /// Ward: the route's summary (lobes, edges, seconds per stage, ...).
    #[schema(value_type = Object)]
    pub summary: Option<serde_json::Value>,
    #[schema(value_type = Object)]
    pub metrics: Option<serde_json::Value>,
    /// Size of the model's LBNL XML, bytes.
    pub storage_bytes: Option<i64>,
    /// Compute time, seconds.
    pub seconds: Option<f64>,
    /// What the model's values are in: `1/sr`, or `relative units` when its scans were raw
    /// detector values kept uncalibrated on purpose.
    pub units: String,
    #[schema(value_type = Object)]
    pub provenance: serde_json::Value,
    pub created_at: String,
}

fn json_col(r: &sqlx::any::AnyRow, col: &str) -> Option<serde_json::Value> {
    r.try_get::<Option<String>, _>(col)
        .ok()
        .flatten()
        .and_then(|s| serde_json::from_str(&s).ok())
}

pub(crate) fn view_from_row(r: &sqlx::any::AnyRow) -> Result<ModelView, sqlx::Error> {
    let scans = json_col(r, "scan_ids_json").unwrap_or(serde_json::Value::Null);
    let options = json_col(r, "options_json").unwrap_or(serde_json::Value::Null);
    Ok(ModelView {
        id: r.try_get("id")?,
        kind: r.try_get("kind")?,
        parameters: json_col(r, "params_json"),
        summary: json_col(r, "summary_json"),
        metrics: json_col(r, "metrics_json"),
        storage_bytes: r.try_get("bytes")?,
        seconds: r.try_get("seconds")?,
        units: r.try_get("units")?,
        provenance: serde_json::json!({
            "scans": scans,
            "options": options,
            "job": r.try_get::<Option<i64>, _>("job_id")?,
            "goniod_version": r.try_get::<String, _>("goniod_version")?,
            "git_hash": r.try_get::<String, _>("git_hash")?,
            "config_hash": r.try_get::<Option<String>, _>("config_hash")?,
            "seed": options.get("seed").cloned().unwrap_or(serde_json::Value::Null),
        }),
        created_at: r.try_get("created_at")?,
    })
}

/// The model columns plus the producing job's options; a macro so SQL stays a static string.
macro_rules! select_models {
    () => {
        "SELECT m.id, m.kind, m.scan_ids_json, m.params_json, m.summary_json,
    m.metrics_json, m.bytes, m.seconds, m.goniod_version, m.git_hash, m.config_hash, m.created_at, m.units,
    (SELECT j.options_json FROM jobs j WHERE j.model_id = m.id ORDER BY j.id LIMIT 1) AS options_json,
    (SELECT j.id FROM jobs j WHERE j.model_id = m.id ORDER BY j.id LIMIT 1) AS job_id
    FROM models m"
    };
}

/// A report file to store: name, content type, body.
type ReportFile = (String, &'static str, Vec<u8>);

/// The report files a compare model carries in its metrics (`"report_files": {name: text}`)
/// go to their own table, so the model row (and every listing of models) stays small. Returns
/// the metrics without them, and the files with their content types.
fn split_report_files(metrics: Option<&str>) -> (Option<String>, Vec<ReportFile>) {
    let Some(text) = metrics else {
        return (None, Vec::new());
    };
    let Ok(serde_json::Value::Object(mut map)) = serde_json::from_str::<serde_json::Value>(text)
    else {
        return (Some(text.to_string()), Vec::new());
    };
    let Some(serde_json::Value::Object(files)) = map.remove("report_files") else {
        return (Some(text.to_string()), Vec::new());
    };
    let files = files
        .into_iter()
        .map(|(name, body)| {
            let ty = content_type(&name);
            let bytes = match body {
                serde_json::Value::String(s) => s.into_bytes(),
                other => other.to_string().into_bytes(),
            };
            (name, ty, bytes)
        })
        .collect();
    (Some(serde_json::Value::Object(map).to_string()), files)
}

/// The content type a report file is served with, by its name's extension.
fn content_type(name: &str) -> &'static str {
    match name.rsplit_once('.').map(|(_, e)| e) {
        Some("svg") => "image/svg+xml",
        Some("json") => "application/json",
        Some("csv") => "text/csv; charset=utf-8",
        Some("md") => "text/markdown; charset=utf-8",
        _ => "text/plain; charset=utf-8",
    }
}

/// Inserts a model inside the caller's write transaction (with its report files); returns its id.
pub(crate) async fn insert_model_in(
    conn: &mut AnyConnection,
    m: &NewModel,
) -> Result<i64, StoreError> {
    let ids = serde_json::to_string(&m.scan_ids).unwrap_or_else(|_| "[]".into());
    let bytes = m.xml.as_ref().map(|x| x.len() as i64);
    let (metrics, files) = split_report_files(m.metrics_json.as_deref());
    let id: i64 = sqlx::query_scalar(
        "INSERT INTO models (kind, scan_ids_json, params_json, summary_json, xml, metrics_json,
            bytes, seconds, goniod_version, git_hash, config_hash, units)
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, COALESCE($12, '1/sr')) RETURNING id",
    )
    .bind(&m.kind)
    .bind(ids)
    .bind(&m.params_json)
    .bind(&m.summary_json)
    .bind(&m.xml)
    .bind(metrics)
    .bind(bytes)
    .bind(m.seconds)
    .bind(crate::VERSION)
    .bind(crate::GIT_HASH)
    .bind(&m.config_hash)
    .bind(&m.units)
    .fetch_one(&mut *conn)
    .await?;
    let mut scans = m.scan_ids.clone();
    scans.sort_unstable();
    scans.dedup();
    for scan in scans {
        sqlx::query("INSERT INTO model_scans (model_id, scan_id) VALUES ($1, $2)")
            .bind(id)
            .bind(scan)
            .execute(&mut *conn)
            .await?;
    }
    for (name, ty, body) in files {
        sqlx::query(
            "INSERT INTO report_files (model_id, name, content_type, body) VALUES ($1, $2, $3, $4)",
        )
        .bind(id)
        .bind(name)
        .bind(ty)
        .bind(body)
        .execute(&mut *conn)
        .await?;
    }
    Ok(id)
}

/// The model listing's SELECT (see `select_models!`), for queries built at run time.
pub(crate) const SELECT_MODELS: &str = select_models!();

impl Store {
    /// Stores a model, stamping goniod's version and git hash.
    pub async fn insert_model(&self, m: &NewModel) -> Result<i64, StoreError> {
        let mut tx = self.begin_write().await?;
        let id = insert_model_in(&mut tx, m).await?;
        tx.commit().await?;
        Ok(id)
    }

    /// One model's record.
    pub async fn model(&self, id: i64) -> Result<Option<ModelRecord>, StoreError> {
        let row = sqlx::query(
            "SELECT id, kind, scan_ids_json, params_json, bytes, seconds, goniod_version, git_hash,
                units
             FROM models WHERE id = $1",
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
        let x: Option<Option<Vec<u8>>> = sqlx::query_scalar("SELECT xml FROM models WHERE id = $1")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        Ok(x.flatten())
    }

    /// Every model as the API shows it, oldest first.
    pub async fn model_views(&self) -> Result<Vec<ModelView>, StoreError> {
        let rows = sqlx::query(concat!(select_models!(), " ORDER BY m.id"))
            .fetch_all(&self.pool)
            .await?;
        let mut v = rows
            .iter()
            .map(view_from_row)
            .collect::<Result<Vec<_>, _>>()?;
        self.add_scan_provenance(&mut v).await?;
        Ok(v)
    }

    /// One model as the API shows it.
    pub async fn model_view(&self, id: i64) -> Result<Option<ModelView>, StoreError> {
        let row = sqlx::query(concat!(select_models!(), " WHERE m.id = $1"))
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        let mut v: Vec<ModelView> = row
            .as_ref()
            .map(view_from_row)
            .transpose()?
            .into_iter()
            .collect();
        self.add_scan_provenance(&mut v).await?;
        Ok(v.pop())
    }

    /// A model's summary JSON (`None` when the model does not exist or has none).
    pub async fn model_summary(&self, id: i64) -> Result<Option<String>, StoreError> {
        let summary: Option<Option<String>> =
            sqlx::query_scalar("SELECT summary_json FROM models WHERE id = $1")
                .bind(id)
                .fetch_optional(&self.pool)
                .await?;
        Ok(summary.flatten())
    }

    /// The report files stored with a model: (name, content type, bytes), by name.
    pub async fn report_files(&self, model: i64) -> Result<Vec<(String, String, i64)>, StoreError> {
        let rows = sqlx::query(
            "SELECT name, content_type, CAST(length(body) AS BIGINT) AS bytes FROM report_files
         WHERE model_id = $1 ORDER BY name",
        )
        .bind(model)
        .fetch_all(&self.pool)
        .await?;
        let files = rows
            .iter()
            .map(|r| {
                Ok((
                    r.try_get("name")?,
                    r.try_get("content_type")?,
                    r.try_get("bytes")?,
                ))
            })
            .collect::<Result<Vec<_>, sqlx::Error>>()?;
        Ok(files)
    }

    /// One report file of a model: (content type, body).
    pub async fn report_file(
        &self,
        model: i64,
        name: &str,
    ) -> Result<Option<(String, Vec<u8>)>, StoreError> {
        let row = sqlx::query(
            "SELECT content_type, body FROM report_files WHERE model_id = $1 AND name = $2",
        )
        .bind(model)
        .bind(name)
        .fetch_optional(&self.pool)
        .await?;
        let Some(row) = row else { return Ok(None) };
        Ok(Some((row.try_get("content_type")?, row.try_get("body")?)))
    }
}
