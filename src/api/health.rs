//! `GET /api/health`: liveness and what the daemon is made of.

use super::AppState;
use crate::device::supervised::Availability;
use axum::extract::State;
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

/// Liveness report.
#[derive(Debug, Serialize, ToSchema)]
pub struct Health {
    /// `ok`, or `degraded` when the daemon answers but cannot do all of its work (the
    /// database refuses writes, the device cannot be reached); `reasons` says why.
    pub status: &'static str,
    pub reasons: Vec<String>,
    pub version: &'static str,
    pub git_hash: &'static str,
    /// Seconds since start-up.
    pub uptime_s: f64,
}

#[utoipa::path(get, path = "/api/health", tag = "service",
    responses((status = 200, body = Health)))]
pub async fn health(State(state): State<AppState>) -> Json<Health> {
    let mut reasons = Vec::new();
    if let Some(why) = state
        .engine_degraded
        .as_ref()
        .and_then(|d| d.borrow().clone())
    {
        reasons.push(why);
    }
    if let Some(a) = &state.device_availability {
        if let Availability::Unavailable { error, .. } = &*a.borrow() {
            reasons.push(format!("device unavailable (retrying): {error}"));
        }
    }
    Json(Health {
        status: if reasons.is_empty() { "ok" } else { "degraded" },
        reasons,
        version: crate::VERSION,
        git_hash: crate::GIT_HASH,
        uptime_s: state.started.elapsed().as_secs_f64(),
    })
}

/// The routes of the health check.
pub fn router() -> axum::Router<super::AppState> {
    use axum::routing;
    axum::Router::new().route("/api/health", routing::get(health))
}
