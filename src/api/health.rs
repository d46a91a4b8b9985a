//! `GET /api/health`: liveness and what the daemon is made of.

use super::AppState;
use axum::extract::State;
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

/// Liveness report.
#[derive(Debug, Serialize, ToSchema)]
pub struct Health {
    /// Always "ok" when the daemon answers.
    pub status: &'static str,
    pub version: &'static str,
    pub git_hash: &'static str,
    /// Seconds since start-up.
    pub uptime_s: f64,
}

#[utoipa::path(get, path = "/api/health", tag = "service",
    responses((status = 200, body = Health)))]
pub async fn health(State(state): State<AppState>) -> Json<Health> {
    Json(Health {
        status: "ok",
        version: crate::VERSION,
        git_hash: crate::GIT_HASH,
        uptime_s: state.started.elapsed().as_secs_f64(),
    })
}
