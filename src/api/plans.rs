//! `POST /api/plans/check`: the dry run of a plan; nothing moves.

use super::error::{ApiError, ApiJson};
use super::AppState;
use crate::acquisition::check::{check, PlanReport};
use crate::acquisition::plan::ScanPlan;
use axum::extract::State;
use axum::Json;

#[utoipa::path(post, path = "/api/plans/check", tag = "plans",
    request_body(content = Object, description = "A scan plan (the JSON form of `goniod plan check`)"),
    responses((status = 200, description = "`{points, duration_s, bytes, violations: [{field, message}]}`", body = Object),
        (status = 400, body = super::error::ErrorBody), (status = 422, body = super::error::ErrorBody)))]
pub async fn check_plan(
    State(state): State<AppState>,
    ApiJson(plan): ApiJson<ScanPlan>,
) -> Result<Json<PlanReport>, ApiError> {
    Ok(Json(check(&plan, &state.instrument)))
}
