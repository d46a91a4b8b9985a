//! `GET /api/device`, `POST /api/device/home`, `POST /api/device/stop`.

use super::error::ApiError;
use super::AppState;
use crate::acquisition::state::RunState;
use crate::device::supervised::Availability;
use crate::device::Goniometer;
use axum::extract::State;
use axum::Json;
use serde::Serialize;
use std::sync::Arc;
use utoipa::ToSchema;

/// The instrument as the API shows it.
#[derive(Debug, Serialize, ToSchema)]
pub struct DeviceView {
    /// True when the driver answers.
    pub connected: bool,
    /// `idle`, `moving` (also for the whole of a running scan), `not-homed`, `connecting`,
    /// `unavailable (retrying)` or `disconnected`.
    pub state: String,
    /// The scan being measured, when one is.
    pub scan: Option<i64>,
    /// Seconds to the next connection attempt while unavailable.
    pub retry_in_s: Option<f64>,
    #[schema(value_type = Object)]
    pub identity: Option<serde_json::Value>,
    /// Axis positions, degrees.
    #[schema(value_type = Object)]
    pub positions: Option<serde_json::Value>,
    /// Detector range mode (`Auto` or `{"Fixed": n}`).
    #[schema(value_type = Object)]
    pub detector_range: Option<serde_json::Value>,
    pub shutter_open: Option<bool>,
    /// Lamp monitor current, amperes.
    pub lamp_a: Option<f64>,
    /// Why the device is not available, when it is not.
    pub error: Option<String>,
}

fn device(state: &AppState) -> Result<Arc<dyn Goniometer>, ApiError> {
    state.device.clone().ok_or_else(|| {
        ApiError::Unavailable(
            state
                .device_error
                .as_deref()
                .unwrap_or("no device")
                .to_string(),
        )
    })
}

/// The scan the engine is measuring now (running or pausing), if any.
fn measuring(state: &AppState) -> Option<i64> {
    let p = state.engine_progress.as_ref()?.borrow().clone()?;
    matches!(p.state, RunState::Running | RunState::Pausing).then_some(p.scan)
}

fn unreachable_view(state: String, error: Option<String>, retry_in_s: Option<f64>) -> DeviceView {
    DeviceView {
        connected: false,
        state,
        scan: None,
        retry_in_s,
        identity: None,
        positions: None,
        detector_range: None,
        shutter_open: None,
        lamp_a: None,
        error,
    }
}

/// Reads identity, status and lamp; a failing device yields `connected: false` and the error.
/// The state is the same wherever the view is built (GET and the event stream): `moving`
/// while the engine measures a scan, whatever instant the device is queried at.
pub async fn view(state: &AppState) -> DeviceView {
    let Some(dev) = state.device.clone() else {
        return unreachable_view("disconnected".into(), state.device_error.clone(), None);
    };
    if let Some(a) = &state.device_availability {
        let a = a.borrow().clone();
        match a {
            Availability::Connected => {}
            Availability::Connecting => return unreachable_view(a.label().into(), None, None),
            Availability::Unavailable {
                ref error,
                retry_in_s,
                ..
            } => {
                // A device that answered before keeps its identity: it is lost, not unknown.
                let id = dev.identity();
                let identity = (!id.serial.is_empty())
                    .then(|| serde_json::to_value(id).ok())
                    .flatten();
                return DeviceView {
                    identity,
                    ..unreachable_view(a.label().into(), Some(error.clone()), Some(retry_in_s))
                };
            }
        }
    }
    let scan = measuring(state);
    let identity = serde_json::to_value(dev.identity()).ok();
    match dev.status().await {
        Ok(st) => {
            let lamp = dev.lamp().await.ok().map(|l| l.current_a);
            DeviceView {
                connected: true,
                scan,
                retry_in_s: None,
                state: if st.moving || scan.is_some() {
                    "moving"
                } else if !st.homed {
                    "not-homed"
                } else {
                    "idle"
                }
                .into(),
                identity,
                positions: serde_json::to_value(st.positions).ok(),
                detector_range: serde_json::to_value(st.range).ok(),
                shutter_open: Some(st.shutter_open),
                lamp_a: lamp,
                error: None,
            }
        }
        Err(e) => DeviceView {
            identity,
            ..unreachable_view("disconnected".into(), Some(e.to_string()), None)
        },
    }
}

#[utoipa::path(get, path = "/api/device", tag = "device",
    responses((status = 200, body = DeviceView)))]
pub async fn get_device(State(state): State<AppState>) -> Json<DeviceView> {
    Json(view(&state).await)
}

#[utoipa::path(post, path = "/api/device/home", tag = "device",
    responses((status = 200, body = DeviceView), (status = 409, body = super::error::ErrorBody),
        (status = 503, body = super::error::ErrorBody)))]
pub async fn home(State(state): State<AppState>) -> Result<Json<DeviceView>, ApiError> {
    if state.scan_running().await {
        return Err(ApiError::Conflict(
            "a scan is running; pause or abort it before homing".into(),
        ));
    }
    let dev = device(&state)?;
    dev.home()
        .await
        .map_err(|e| ApiError::Unavailable(format!("home failed: {e}")))?;
    // No scan is measuring: the light stays off.
    dev.set_shutter(false).await.map_err(|e| {
        ApiError::Unavailable(format!("closing the shutter after homing failed: {e}"))
    })?;
    let v = view(&state).await;
    state.events.publish(super::events::EventKind::Device, &v);
    Ok(Json(v))
}

#[utoipa::path(post, path = "/api/device/stop", tag = "device",
    responses((status = 200, body = DeviceView), (status = 503, body = super::error::ErrorBody)))]
pub async fn stop(State(state): State<AppState>) -> Result<Json<DeviceView>, ApiError> {
    let dev = device(&state)?;
    dev.stop()
        .await
        .map_err(|e| ApiError::Unavailable(format!("stop failed: {e}")))?;
    let v = view(&state).await;
    state.events.publish(super::events::EventKind::Device, &v);
    Ok(Json(v))
}

/// The routes of the device.
pub fn router() -> axum::Router<super::AppState> {
    use axum::routing;
    axum::Router::new()
        .route("/api/device", routing::get(get_device))
        .route("/api/device/home", routing::post(home))
        .route("/api/device/stop", routing::post(stop))
}
