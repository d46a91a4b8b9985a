//! Models: what the fits produced, with their errors, size, time and provenance.

use super::error::{ApiError, ApiPath};
use super::scans::parse_id;
use super::AppState;
use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;
use sqlx::Row;
use utoipa::ToSchema;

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

fn json_col(r: &sqlx::sqlite::SqliteRow, col: &str) -> Option<serde_json::Value> {
    r.try_get::<Option<String>, _>(col)
        .ok()
        .flatten()
        .and_then(|s| serde_json::from_str(&s).ok())
}

fn view_from_row(r: &sqlx::sqlite::SqliteRow) -> Result<ModelView, sqlx::Error> {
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

#[utoipa::path(get, path = "/api/models", tag = "models", responses((status = 200, body = [ModelView])))]
pub async fn list(State(state): State<AppState>) -> Result<Json<Vec<ModelView>>, ApiError> {
    let rows = sqlx::query(concat!(select_models!(), " ORDER BY m.id"))
        .fetch_all(state.store.pool())
        .await
        .map_err(ApiError::from_sql)?;
    let v = rows
        .iter()
        .map(view_from_row)
        .collect::<Result<Vec<_>, _>>()
        .map_err(ApiError::internal)?;
    Ok(Json(v))
}

#[utoipa::path(get, path = "/api/models/{id}", tag = "models",
    params(("id" = i64, Path, description = "Model id")),
    responses((status = 200, body = ModelView), (status = 404, body = super::error::ErrorBody)))]
pub async fn get(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<ModelView>, ApiError> {
    let id = parse_id("model", &id)?;
    let row = sqlx::query(concat!(select_models!(), " WHERE m.id = ?"))
        .bind(id)
        .fetch_optional(state.store.pool())
        .await
        .map_err(ApiError::from_sql)?
        .ok_or_else(|| ApiError::NotFound(format!("no model {id}")))?;
    Ok(Json(view_from_row(&row).map_err(ApiError::internal)?))
}

#[utoipa::path(get, path = "/api/models/{id}/xml", tag = "models",
    params(("id" = i64, Path, description = "Model id")),
    responses((status = 200, description = "LBNL XML BSDF", content_type = "application/xml"),
        (status = 404, body = super::error::ErrorBody)))]
pub async fn xml(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Response, ApiError> {
    let id = parse_id("model", &id)?;
    let xml = state
        .store
        .model_xml(id)
        .await
        .map_err(ApiError::from_store)?
        .ok_or_else(|| ApiError::NotFound(format!("model {id} has no XML (or does not exist)")))?;
    Ok((
        [
            (header::CONTENT_TYPE, "application/xml".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"model-{id}.xml\""),
            ),
        ],
        xml,
    )
        .into_response())
}
