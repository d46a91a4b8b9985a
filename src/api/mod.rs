//! REST API (shell layer): axum handlers, one module per resource.
//!
//! Handlers receive state handles (config, store, run engine, queue, event hub) through
//! [`AppState`], never globals. Errors are one [`error::ApiError`] type with one mapping to
//! status codes. The OpenAPI document is generated from the handlers' annotations and served at
//! `GET /api/openapi.json`.

pub mod auth;
pub mod console;
pub mod device;
pub mod error;
pub mod events;
pub mod health;
pub mod jobs;
pub mod models;
pub mod plan_text;
pub mod plans;
pub mod reports;
pub mod samples;
pub mod scans;

use crate::acquisition::engine::{EngineHandle, Progress};
use crate::acquisition::kinematics::InstrumentModel;
use crate::acquisition::state::RunState;
use crate::config::Config;
use crate::device::Goniometer;
use crate::jobs::Queue;
use crate::store::Store;
use axum::extract::{DefaultBodyLimit, FromRef};
use axum::routing::{get, post};
use axum::{Json, Router};
use error::{ApiError, BODY_LIMIT};
use events::EventHub;
use std::sync::Arc;
use std::time::Instant;
use tokio::sync::{watch, Notify};
use utoipa::OpenApi;

/// Shared handles every handler may use.
#[derive(Clone)]
pub struct AppState {
    pub config: Arc<Config>,
    pub events: EventHub,
    pub started: Instant,
    pub store: Store,
    pub queue: Queue,
    /// The instrument; `None` when it could not be reached (see `device_error`).
    pub device: Option<Arc<dyn Goniometer>>,
    pub device_error: Option<String>,
    /// Whether the device can be reached (the daemon retries in the background).
    pub device_availability: Option<watch::Receiver<crate::device::supervised::Availability>>,
    /// Why the run engine cannot do its work right now (the database refuses writes).
    pub engine_degraded: Option<watch::Receiver<Option<String>>>,
    /// The run engine; `None` without a device.
    pub engine: Option<Arc<EngineHandle>>,
    pub engine_progress: Option<watch::Receiver<Option<Progress>>>,
    /// What plans are checked and costed against.
    pub instrument: InstrumentModel,
    /// Wakes idle job workers when a job is queued.
    pub wake_workers: Arc<Notify>,
}

impl AppState {
    /// True while the engine is measuring a scan (the device is busy).
    pub async fn scan_running(&self) -> bool {
        match self
            .store
            .scans_in_states(&[
                RunState::Running.as_str(),
                RunState::Pausing.as_str(),
                RunState::Stopping.as_str(),
            ])
            .await
        {
            Ok(v) => !v.is_empty(),
            Err(_) => false,
        }
    }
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
    paths(
        health::health,
        events::events,
        device::get_device,
        device::home,
        device::stop,
        plans::check_plan,
        plan_text::parse_plan,
        samples::samples,
        scans::create,
        scans::list,
        scans::get,
        scans::pause,
        scans::resume,
        scans::abort,
        scans::interruptions,
        scans::files,
        scans::file,
        jobs::create,
        jobs::list,
        jobs::get,
        reports::index,
        reports::file,
        models::list,
        models::get,
        models::xml
    ),
    components(schemas(
        health::Health,
        error::ErrorBody,
        device::DeviceView,
        scans::NewScanBody,
        scans::Created,
        scans::ProgressView,
        scans::ScanView,
        scans::AbortBody,
        scans::FileEntry,
        jobs::NewJobBody,
        crate::jobs::JobView,
        reports::ReportView,
        reports::ReportFile,
        models::ModelView,
        samples::SamplesPage,
        samples::SegmentSamples
    ))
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
        .route("/api/device", get(device::get_device))
        .route("/api/device/home", post(device::home))
        .route("/api/device/stop", post(device::stop))
        .route("/api/plans/check", post(plans::check_plan))
        .route("/api/plans/parse", post(plan_text::parse_plan))
        .route("/api/scans/{id}/samples", get(samples::samples))
        .route("/api/scans", post(scans::create).get(scans::list))
        .route("/api/scans/{id}", get(scans::get))
        .route("/api/scans/{id}/pause", post(scans::pause))
        .route("/api/scans/{id}/resume", post(scans::resume))
        .route("/api/scans/{id}/abort", post(scans::abort))
        .route("/api/scans/{id}/interruptions", get(scans::interruptions))
        .route("/api/scans/{id}/files", get(scans::files))
        .route("/api/scans/{id}/files/{name}", get(scans::file))
        .route("/api/jobs", post(jobs::create).get(jobs::list))
        .route("/api/jobs/{id}", get(jobs::get))
        .route("/api/jobs/{id}/report", get(reports::index))
        .route("/api/jobs/{id}/report/{file}", get(reports::file))
        .route("/api/models", get(models::list))
        .route("/api/models/{id}", get(models::get))
        .route("/api/models/{id}/xml", get(models::xml))
        .merge(console::router())
        .fallback(not_found)
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            auth::require_token,
        ))
        .layer(DefaultBodyLimit::max(BODY_LIMIT))
        .with_state(state)
}
