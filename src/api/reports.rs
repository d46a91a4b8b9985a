//! Reports of `compare` jobs: the candidate table and the charts, as stored with the job's
//! model (migration 0004, table `report_files`).
//!
//! * `GET /api/jobs/{id}/report`: the job's report index, a [`ReportView`]: the file list
//!   (name, content type, bytes, URL) and the comparison itself (`candidates.json`: one object
//!   per candidate with `label`, `method`, `format`, `resolution`, `seconds`, `peak_bytes`,
//!   `bytes`, `gzip_bytes`, `error {rel_rms, log_rms, hemi_err}`, `truth_error`,
//!   `heldout_error`, `per_incident`, plus `measured`, `pareto_time`, `pareto_storage`).
//! * `GET /api/jobs/{id}/report/{file}`: one file (`candidates.json`, `candidates.csv`,
//!   `candidates.md`, `error_vs_time.svg`, `error_vs_storage.svg`, `per_incident.svg`,
//!   `hemisphere_map.svg`) with its content type, or one candidate's model file
//!   (`models/ward-tt3-g4.xml`, `models/walter-params.json`: the `file` of its row in
//!   `candidates.json`), served as a download under its own name.

use super::error::{ApiError, ApiPath};
use super::scans::parse_id;
use super::AppState;
use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

/// One file of a report.
#[derive(Debug, Serialize, ToSchema)]
pub struct ReportFile {
    pub name: String,
    pub content_type: String,
    pub bytes: i64,
    /// Where to fetch it.
    pub url: String,
}

/// A compare job's report.
#[derive(Debug, Serialize, ToSchema)]
pub struct ReportView {
    pub job: i64,
    pub model: i64,
    pub files: Vec<ReportFile>,
    /// The comparison (`candidates.json`).
    #[schema(value_type = Object)]
    pub comparison: Option<serde_json::Value>,
}

/// The content type a report file is served with: the stored one, except that model files
/// say what they are (the store files XML as plain text).
fn content_type(name: &str, stored: String) -> String {
    if name.ends_with(".xml") {
        "application/xml".into()
    } else {
        stored
    }
}

/// The model of a finished compare job, or a 404 saying why there is none.
async fn report_model(state: &AppState, job: i64) -> Result<i64, ApiError> {
    let rec = state
        .store
        .job(job)
        .await
        .map_err(ApiError::from_store)?
        .ok_or_else(|| ApiError::NotFound(format!("no job {job}")))?;
    if rec.kind != "compare" {
        return Err(ApiError::NotFound(format!(
            "job {job} is a {} job; only compare jobs have reports",
            rec.kind
        )));
    }
    rec.model.ok_or_else(|| {
        ApiError::NotFound(format!("job {job} has no report yet (state {})", rec.state))
    })
}

#[utoipa::path(get, path = "/api/jobs/{id}/report", tag = "jobs",
    params(("id" = i64, Path, description = "Job id (a compare job)")),
    responses((status = 200, body = ReportView), (status = 404, body = super::error::ErrorBody)))]
pub async fn index(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<ReportView>, ApiError> {
    let id = parse_id("job", &id)?;
    let model = report_model(&state, id).await?;
    let files = state
        .store
        .report_files(model)
        .await
        .map_err(ApiError::from_store)?
        .into_iter()
        .map(|(name, stored, bytes)| ReportFile {
            url: format!("/api/jobs/{id}/report/{name}"),
            content_type: content_type(&name, stored),
            bytes,
            name,
        })
        .collect();
    let summary = state
        .store
        .model_summary(model)
        .await
        .map_err(ApiError::from_store)?;
    Ok(Json(ReportView {
        job: id,
        model,
        files,
        comparison: summary.and_then(|s| serde_json::from_str(&s).ok()),
    }))
}

#[utoipa::path(get, path = "/api/jobs/{id}/report/{file}", tag = "jobs",
    params(("id" = i64, Path, description = "Job id (a compare job)"),
        ("file" = String, Path, description = "File name from the report index; a candidate's model file is `models/<name>`")),
    responses((status = 200, description = "the file (SVG, JSON, CSV or Markdown; a model file as XML or JSON, with `Content-Disposition: attachment`)"),
        (status = 404, body = super::error::ErrorBody)))]
pub async fn file(
    State(state): State<AppState>,
    ApiPath((id, name)): ApiPath<(String, String)>,
) -> Result<Response, ApiError> {
    let id = parse_id("job", &id)?;
    let model = report_model(&state, id).await?;
    let (ct, body) = state
        .store
        .report_file(model, &name)
        .await
        .map_err(ApiError::from_store)?
        .ok_or_else(|| ApiError::NotFound(format!("job {id}'s report has no file {name:?}")))?;
    let ct = content_type(&name, ct);
    match name.strip_prefix("models/") {
        // A model file downloads under its candidate's name (labels are `[a-z0-9-]`, so the
        // header needs no quoting beyond the quotes).
        Some(base) => Ok((
            [
                (header::CONTENT_TYPE, ct),
                (
                    header::CONTENT_DISPOSITION,
                    format!(
                        "attachment; filename=\"{}\"",
                        base.replace(['"', '\\'], "_")
                    ),
                ),
            ],
            body,
        )
            .into_response()),
        None => Ok(([(header::CONTENT_TYPE, ct)], body).into_response()),
    }
}

/// The routes of compare jobs' reports.
pub fn router() -> axum::Router<super::AppState> {
    use axum::routing;
    axum::Router::new()
        .route("/api/jobs/{id}/report", routing::get(index))
        // A wildcard: model files live under `models/`.
        .route("/api/jobs/{id}/report/{*file}", routing::get(file))
}
