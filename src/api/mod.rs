//! REST API (shell layer): axum handlers, one module per resource.
//!
//! Handlers receive state handles (config, store, run engine, queue, event hub) through
//! [`AppState`], never globals. Errors are one [`error::ApiError`] type with one mapping to
//! status codes. The OpenAPI document is generated from the handlers' annotations and served at
//! `GET /api/openapi.json`.

pub mod auth;
pub mod error;
pub mod events;
pub mod health;

use crate::config::Config;
use axum::extract::{DefaultBodyLimit, FromRef};
use axum::routing::get;
use axum::{Json, Router};
use error::{ApiError, BODY_LIMIT};
use events::EventHub;
use std::sync::Arc;
use std::time::Instant;
use utoipa::OpenApi;

/// Shared handles every handler may use.
#[derive(Clone)]
pub struct AppState {
    pub config: Arc<Config>,
    pub events: EventHub,
    pub started: Instant,
}

impl FromRef<AppState> for EventHub {
    fn from_ref(s: &AppState) -> EventHub {
        s.events.clone()
    }
}

/// The OpenAPI description of everything the router serves.
#[derive(OpenApi)]
#[openapi(
    info(
        title = "goniod",
        description = "REST API of goniod, the pgII gonio-photometer daemon"
    ),
    paths(health::health, events::events),
    components(schemas(health::Health, error::ErrorBody))
)]
pub struct ApiDoc;

async fn openapi() -> Json<utoipa::openapi::OpenApi> {
    Json(ApiDoc::openapi())
}

async fn not_found() -> ApiError {
    ApiError::NotFound("no such endpoint".into())
}

/// The whole router with its layers: body limit, token check, JSON 404s.
pub fn router(state: AppState) -> Router {
    Router::new()
        .route("/api/health", get(health::health))
        .route("/api/openapi.json", get(openapi))
        .route("/api/events", get(events::events))
        .fallback(not_found)
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            auth::require_token,
        ))
        .layer(DefaultBodyLimit::max(BODY_LIMIT))
        .with_state(state)
}
