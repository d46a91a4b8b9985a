//! `POST /api/plans/check`: the dry run of a plan; nothing moves.

use super::error::{ApiError, ApiJson};
use super::AppState;
use crate::acquisition::check::{check, PlanReport};
use crate::acquisition::duration::{self, DurationModel};
use crate::acquisition::plan::ScanPlan;
use axum::extract::State;
use axum::Json;

#[utoipa::path(post, path = "/api/plans/check", tag = "plans",
    request_body(content = ScanPlan, description = "A scan plan (the JSON form of `goniod plan check`)"),
    responses((status = 200, description = "`{points, duration_s, device_s, clock_factor, instrument, bytes, violations: [{field, message}], warnings: [{field, message}]}`", body = Object),
        (status = 400, body = super::error::ErrorBody), (status = 422, body = super::error::ErrorBody)))]
pub async fn check_plan(
    State(state): State<AppState>,
    ApiJson(plan): ApiJson<ScanPlan>,
) -> Result<Json<PlanReport>, ApiError> {
    Ok(Json(check(
        &plan,
        duration_model(&state),
        &instrument_label(&state),
    )))
}

/// The duration model of this daemon: the instrument it plans with and its configured clock
/// factor. The plan check and the queued scans' ETA both use it.
pub fn duration_model(state: &AppState) -> DurationModel<'_> {
    DurationModel::new(
        &state.instrument,
        duration::clock_factor(&state.config.device),
    )
}

/// Names the instrument model plans are checked against: the connected device's, or the
/// offline model the daemon fell back to.
pub fn instrument_label(state: &AppState) -> String {
    match &state.device {
        Some(d) => {
            let id = d.identity();
            format!(
                "{} {} {} (as it reports itself)",
                id.vendor, id.model, id.serial
            )
        }
        None => duration::offline_instrument(&state.config.device).1,
    }
}

/// The routes of plan checks.
pub fn router() -> axum::Router<super::AppState> {
    use axum::routing;
    axum::Router::new().route("/api/plans/check", routing::post(check_plan))
}
