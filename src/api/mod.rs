//! REST API (shell layer): axum handlers, one module per resource.
//!
//! Handlers receive state handles (config, store, run engine, queue, event hub) through
//! [`AppState`], never globals. Errors are one [`error::ApiError`] type with one mapping to
//! status codes, and every rejection (axum's own included) has the JSON error body. Requests
//! from other sites or for foreign host names are refused before routing (see [`guard`]). The
//! OpenAPI document is generated from the handlers' annotations and served at
//! `GET /api/openapi.json`; [`SecurityAddon`] adds the token scheme and the answers every
//! operation can get from the middleware (401, 403, 415).

pub mod auth;
pub mod console;
pub mod device;
pub mod error;
pub mod events;
pub mod guard;
pub mod health;
pub mod index;
pub mod jobs;
pub mod models;
pub mod openapi;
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
use axum::routing::get;
use axum::{Json, Router};
use error::{ApiError, BODY_LIMIT};
use events::EventHub;
use openapi::DocsAddon;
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
    modifiers(&SecurityAddon, &DocsAddon),
    info(
        title = "goniod",
        description = "REST API of goniod, the pgII gonio-photometer daemon"
    ),
    paths(
        index::index,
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
        jobs::JobCreated,
        crate::jobs::JobView,
        reports::ReportView,
        reports::ReportFile,
        models::ModelView,
        samples::SamplesPage,
        samples::SegmentSamples
    ))
)]
pub struct ApiDoc;

/// The name of the bearer-token scheme in the OpenAPI document.
pub const TOKEN_SCHEME: &str = "bearer_token";

/// Declares the `[api] token` bearer scheme, puts it on every state-changing operation with its
/// 401 and the content-type rule's 415, and gives every operation the 403 of the Host and
/// Origin checks, all from the one place where the middleware is layered.
pub struct SecurityAddon;

impl utoipa::Modify for SecurityAddon {
    fn modify(&self, doc: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{
            HttpAuthScheme, HttpBuilder, SecurityRequirement, SecurityScheme,
        };
        use utoipa::openapi::{ContentBuilder, Ref, RefOr, ResponseBuilder};
        let components = doc.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            TOKEN_SCHEME,
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some(
                        "`Authorization: Bearer <token>` with the `[api] token` of the daemon's \
                         configuration; required on every state-changing request when a token is \
                         set (always when the daemon listens beyond loopback).",
                    ))
                    .build(),
            ),
        );
        let error = |description: &str| -> RefOr<utoipa::openapi::Response> {
            RefOr::T(
                ResponseBuilder::new()
                    .description(description)
                    .content(
                        "application/json",
                        ContentBuilder::new()
                            .schema(Some(Ref::from_schema_name("ErrorBody")))
                            .build(),
                    )
                    .build(),
            )
        };
        for item in doc.paths.paths.values_mut() {
            let ops = [
                (&mut item.get, false),
                (&mut item.head, false),
                (&mut item.post, true),
                (&mut item.put, true),
                (&mut item.patch, true),
                (&mut item.delete, true),
            ];
            for (op, mutating) in ops {
                let Some(op) = op.as_mut() else { continue };
                let r = &mut op.responses.responses;
                r.entry("403".into()).or_insert_with(|| {
                    error(if mutating {
                        "the Host header is not this daemon's address, or the request comes \
                         from another site (Origin, Sec-Fetch-Site)"
                    } else {
                        "the Host header is not this daemon's address"
                    })
                });
                if mutating {
                    r.entry("401".into()).or_insert_with(|| {
                        error("missing or wrong API token (when `[api] token` is set)")
                    });
                    r.entry("415".into()).or_insert_with(|| {
                        error("the request does not declare `Content-Type: application/json` (needed even without a body)")
                    });
                    op.security = Some(vec![SecurityRequirement::new(
                        TOKEN_SCHEME,
                        Vec::<String>::new(),
                    )]);
                }
            }
        }
    }
}

async fn openapi() -> Json<utoipa::openapi::OpenApi> {
    Json(ApiDoc::openapi())
}

async fn not_found() -> ApiError {
    ApiError::NotFound("no such endpoint".into())
}

/// The whole router with its layers, outermost first (each resource module contributes its
/// routes with its own `router()`): every error as JSON, the body limit,
/// request-target length, Host and Origin checks, the token check, the content-type rule.
/// Serve it with `into_make_service_with_connect_info::<guard::ServerAddr>()` so the Host check
/// knows the port the OS chose.
pub fn router(state: AppState) -> Router {
    Router::new()
        .route("/api/openapi.json", get(openapi))
        .merge(health::router())
        .merge(events::router())
        .merge(device::router())
        .merge(plans::router())
        .merge(plan_text::router())
        .merge(scans::router())
        .merge(samples::router())
        .merge(jobs::router())
        .merge(reports::router())
        .merge(models::router())
        .merge(index::router())
        .merge(console::router())
        .fallback(not_found)
        .layer(axum::middleware::from_fn(guard::require_json))
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            auth::require_token,
        ))
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            guard::check_site,
        ))
        .layer(DefaultBodyLimit::max(BODY_LIMIT))
        .layer(axum::middleware::from_fn(error::json_errors))
        .with_state(state)
}
