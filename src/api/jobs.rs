//! Jobs: queue a fit on one or more scans and follow it.

use super::error::{ApiError, ApiJson, ApiPath};
use super::events::EventKind;
use super::scans::parse_id;
use super::AppState;
use crate::jobs::fits::check_options;
use crate::jobs::JobView;
use axum::extract::State;
use axum::http::StatusCode;
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// `POST /api/jobs` body: `scan` or `scans` (several scans make one data set).
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewJobBody {
    #[serde(default)]
    pub scan: Option<i64>,
    #[serde(default)]
    pub scans: Option<Vec<i64>>,
    /// `walter`, `ward` or `compare`.
    pub kind: String,
    /// The matching CLI flags in snake_case (`exclude_above` for `--exclude-above`); `{}`
    /// takes every default. The keys of each kind: `WalterJobOptions`, `WardJobOptions`,
    /// `CompareJobOptions`. The kebab-case spelling is deprecated but still accepted (with a
    /// warning in the answer).
    #[serde(default = "empty_object")]
    #[schema(value_type = Object)]
    pub options: serde_json::Value,
}

/// `201` body of `POST /api/jobs`.
#[derive(Debug, Serialize, ToSchema)]
pub struct JobCreated {
    pub id: i64,
    /// Deprecation notes about the options (absent when there are none).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
}

fn empty_object() -> serde_json::Value {
    serde_json::json!({})
}

#[utoipa::path(post, path = "/api/jobs", tag = "jobs", request_body = NewJobBody,
    responses((status = 201, body = JobCreated), (status = 404, body = super::error::ErrorBody),
        (status = 422, body = super::error::ErrorBody)))]
pub async fn create(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<NewJobBody>,
) -> Result<(StatusCode, Json<JobCreated>), ApiError> {
    let scans: Vec<i64> = match (body.scan, body.scans) {
        (Some(s), None) => vec![s],
        (None, Some(v)) if !v.is_empty() => v,
        (None, Some(_)) => return Err(ApiError::validation("scans", "must not be empty")),
        (Some(_), Some(_)) => {
            return Err(ApiError::validation(
                "scan",
                "give `scan` or `scans`, not both",
            ))
        }
        (None, None) => return Err(ApiError::validation("scan", "missing `scan` (or `scans`)")),
    };
    if scans.len() > 100 {
        return Err(ApiError::validation("scans", "at most 100 scans per job"));
    }
    let checked = check_options(&body.kind, &body.options)
        .map_err(|(field, message)| ApiError::validation(field, message))?;
    for note in &checked.deprecated {
        tracing::warn!(kind = %body.kind, "job options: {note}");
    }
    for (k, id) in scans.iter().enumerate() {
        let found = match state.store.scan(*id).await {
            Ok(_) => true,
            Err(crate::store::StoreError::NoScan(_)) => false,
            Err(e) => return Err(ApiError::from_store(e)),
        };
        if !found {
            let field = if body.scan.is_some() {
                "scan".to_string()
            } else {
                format!("scans[{k}]")
            };
            return Err(ApiError::Validation {
                message: format!("no scan {id}"),
                field: Some(field),
            });
        }
    }
    let id = state
        .queue
        .enqueue(
            &body.kind,
            &scans,
            &checked.options,
            state.config.jobs.max_attempts,
        )
        .await
        .map_err(ApiError::from_store)?;
    state.wake_workers.notify_waiters();
    if let Ok(Some(v)) = state.queue.get(id).await {
        state.events.publish(EventKind::Job, &v);
    }
    Ok((
        StatusCode::CREATED,
        Json(JobCreated {
            id,
            warnings: checked.deprecated,
        }),
    ))
}

#[utoipa::path(get, path = "/api/jobs", tag = "jobs", responses((status = 200, body = [JobView])))]
pub async fn list(State(state): State<AppState>) -> Result<Json<Vec<JobView>>, ApiError> {
    Ok(Json(
        state.queue.list().await.map_err(ApiError::from_store)?,
    ))
}

#[utoipa::path(get, path = "/api/jobs/{id}", tag = "jobs",
    params(("id" = i64, Path, description = "Job id")),
    responses((status = 200, body = JobView), (status = 404, body = super::error::ErrorBody)))]
pub async fn get(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<JobView>, ApiError> {
    let id = parse_id("job", &id)?;
    state
        .queue
        .get(id)
        .await
        .map_err(ApiError::from_store)?
        .map(Json)
        .ok_or_else(|| ApiError::NotFound(format!("no job {id}")))
}

/// The routes of jobs.
pub fn router() -> axum::Router<super::AppState> {
    use axum::routing;
    axum::Router::new()
        .route("/api/jobs", routing::post(create).get(list))
        .route("/api/jobs/{id}", routing::get(get))
}
