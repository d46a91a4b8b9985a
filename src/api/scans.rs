//! Scans: create, list, follow, pause/resume/abort, interruptions and pab-opto files.

use super::error::{ApiError, ApiJson, ApiPath, ApiQuery};
use super::events::EventKind;
use super::AppState;
use crate::acquisition::duration::DurationModel;
use crate::acquisition::engine::{self, EngineError, RunCommand, Submission};
use crate::acquisition::plan::ScanPlan;
use crate::acquisition::state::RunState;
use crate::store::catalogue::{Page, ScanFilter, StoreFilterError};
use crate::store::{InterruptionRecord, ScanRecord, StoreError};
use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// `POST /api/scans` body.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewScanBody {
    /// Free-text sample label. The simulated device's BSDF comes from `[device] material`.
    pub material: String,
    /// The scan plan, as `POST /api/plans/check` takes it.
    pub plan: ScanPlan,
    /// Who runs the scan (provenance).
    #[serde(default)]
    pub operator: Option<String>,
}

/// `201` body of a creation.
#[derive(Debug, Serialize, ToSchema)]
pub struct Created {
    pub id: i64,
}

/// Progress in samples.
#[derive(Debug, Serialize, ToSchema, Clone, Copy)]
pub struct ProgressView {
    pub done: u64,
    pub total: u64,
    /// Estimated seconds to go (0 when over).
    pub eta_s: f64,
}

/// A scan as the API shows it.
#[derive(Debug, Serialize, ToSchema)]
pub struct ScanView {
    pub id: i64,
    pub material: String,
    /// queued, running, pausing, paused, suspended, stopping, done, aborted or failed.
    pub state: String,
    pub state_reason: Option<String>,
    pub progress: ProgressView,
    /// `device` or `import`.
    pub source: String,
    /// What the stored values are in: `1/sr`, or `relative units` for raw detector values
    /// imported without a flux reference (`goniod import --relative`).
    pub units: String,
    /// The instrument that measured it (`[device] instrument` of its daemon); null for
    /// imports and scans from before instruments were recorded.
    pub instrument: Option<String>,
    pub created_at: String,
    pub started_at: Option<String>,
    pub finished_at: Option<String>,
    #[schema(value_type = Object)]
    pub provenance: serde_json::Value,
}

/// `POST /api/scans/{id}/abort` body (optional).
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AbortBody {
    #[serde(default)]
    pub reason: Option<String>,
}

/// One pab-opto file of a scan.
#[derive(Debug, Serialize, ToSchema)]
pub struct FileEntry {
    pub name: String,
    pub bytes: u64,
}

pub(crate) fn parse_id(kind: &str, raw: &str) -> Result<i64, ApiError> {
    raw.parse::<i64>()
        .ok()
        .filter(|id| *id > 0)
        .ok_or_else(|| ApiError::NotFound(format!("no {kind} {raw:?}")))
}

fn store_error(e: StoreError) -> ApiError {
    ApiError::from_store(e)
}

/// Longest material name or operator the API stores.
const MAX_NAME: usize = 200;
/// Longest abort reason the API stores.
const MAX_REASON: usize = 2000;

async fn record(state: &AppState, id: i64) -> Result<ScanRecord, ApiError> {
    state.store.scan(id).await.map_err(store_error)
}

/// Builds the view; the running scan's ETA comes from the engine, a queued or paused one's from
/// the same duration model over its plan (the part not yet stored).
pub async fn view(state: &AppState, rec: ScanRecord) -> ScanView {
    let live = state
        .engine_progress
        .as_ref()
        .and_then(|rx| rx.borrow().clone())
        .filter(|p| p.scan == rec.id);
    let final_state = RunState::parse(&rec.state).is_some_and(|s| s.is_final());
    // While the database refuses writes the engine's live state is the true one.
    let (state_now, reason_now) = match live.as_ref().filter(|p| p.reason.is_some()) {
        Some(p) if !final_state => (p.state.as_str().to_string(), p.reason.clone()),
        _ => (rec.state.clone(), rec.state_reason.clone()),
    };
    let progress = match live {
        Some(p) if !final_state => ProgressView {
            done: p.done,
            total: p.total,
            eta_s: p.eta_s.max(0.0),
        },
        _ => {
            let eta_s = if final_state || rec.total_samples == 0 {
                0.0
            } else {
                engine::scan_plan(&rec)
                    .ok()
                    .map(|(plan, inst)| {
                        let inst = inst.unwrap_or_else(|| state.instrument.clone());
                        let clock = super::plans::duration_model(state).clock_factor;
                        let left = 1.0 - rec.done_samples as f64 / rec.total_samples as f64;
                        DurationModel::new(&inst, clock).plan(&plan).wall_s * left.clamp(0.0, 1.0)
                    })
                    .unwrap_or(0.0)
            };
            ProgressView {
                done: rec.done_samples,
                total: rec.total_samples,
                eta_s,
            }
        }
    };
    let device: serde_json::Value = rec
        .device_json
        .as_deref()
        .and_then(|d| serde_json::from_str(d).ok())
        .unwrap_or(serde_json::Value::Null);
    ScanView {
        id: rec.id,
        material: rec.material,
        state: state_now,
        state_reason: reason_now,
        progress,
        source: rec.source,
        units: rec.units,
        instrument: rec.instrument,
        created_at: rec.created_at,
        started_at: rec.started_at,
        finished_at: rec.finished_at,
        provenance: serde_json::json!({
            "goniod_version": rec.goniod_version,
            "git_hash": rec.git_hash,
            "config_hash": rec.config_hash,
            "device": device,
            "firmware": rec.device_firmware,
            "operator": rec.operator,
            "seed": rec.seed,
            "calibration": rec.calibration_json.as_deref().and_then(|c| serde_json::from_str::<serde_json::Value>(c).ok()),
            "import_calibration": rec.import_calibration_json.as_deref().and_then(|c| serde_json::from_str::<serde_json::Value>(c).ok()),
            "content_hash": rec.content_hash,
        }),
    }
}

#[utoipa::path(post, path = "/api/scans", tag = "scans", request_body = NewScanBody,
    responses((status = 201, body = Created), (status = 400, body = super::error::ErrorBody),
        (status = 413, body = super::error::ErrorBody), (status = 422, body = super::error::ErrorBody)))]
pub async fn create(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<NewScanBody>,
) -> Result<(StatusCode, Json<Created>), ApiError> {
    let material = body.material.trim();
    crate::text::check_name("material", material)?;
    if material.is_empty() || material.len() > MAX_NAME {
        return Err(ApiError::validation(
            "material",
            format!("must be 1 to {MAX_NAME} characters"),
        ));
    }
    let operator = body
        .operator
        .as_deref()
        .map(str::trim)
        .filter(|o| !o.is_empty());
    if let Some(o) = operator {
        crate::text::check_name("operator", o)?;
        if o.len() > MAX_NAME {
            return Err(ApiError::validation(
                "operator",
                format!("must be at most {MAX_NAME} characters"),
            ));
        }
    }
    let sub = Submission {
        material: material.to_string(),
        operator: operator.map(str::to_string),
        config_hash: Some(state.config.provenance_hash()),
        seed: Some(state.config.device.seed as i64),
        instrument: Some(state.config.device.instrument.clone()),
    };
    let id = engine::submit(&state.store, &body.plan, &state.instrument, &sub)
        .await
        .map_err(|e| match e {
            EngineError::Invalid(v) => {
                let field = v.first().map(|x| format!("plan.{}", x.field));
                let message = v
                    .iter()
                    .map(|x| format!("plan.{}: {}", x.field, x.message))
                    .collect::<Vec<_>>()
                    .join("; ");
                ApiError::Validation { message, field }
            }
            EngineError::Store(e) => ApiError::from_store(e),
            other => ApiError::internal(other),
        })?;
    if let Ok(rec) = state.store.scan(id).await {
        let v = view(&state, rec).await;
        state.events.publish(EventKind::Scan, &v);
    }
    Ok((StatusCode::CREATED, Json(Created { id })))
}

/// Scans of the whole database, every instrument's, filtered and a page at a time (oldest
/// first). `X-Total-Count` says how many match; `Link: rel="next"` names the next page while
/// there is one.
#[utoipa::path(get, path = "/api/scans", tag = "scans", params(ScanFilter),
    responses((status = 200, body = [ScanView],
        headers(("X-Total-Count" = u64, description = "Scans the filter matches"),
                ("Link" = String, description = "The next page, rel=\"next\""))),
        (status = 422, body = super::error::ErrorBody)))]
pub async fn list(
    State(state): State<AppState>,
    ApiQuery(f): ApiQuery<ScanFilter>,
) -> Result<Response, ApiError> {
    let page = state.store.scan_page(&f).await.map_err(filter_error)?;
    let mut out = Vec::with_capacity(page.items.len());
    for r in page.items.iter().cloned() {
        out.push(view(&state, r).await);
    }
    let mut q = Vec::new();
    for (k, v) in [
        ("instrument", &f.instrument),
        ("material", &f.material),
        ("state", &f.state),
        ("created_after", &f.created_after),
        ("created_before", &f.created_before),
    ] {
        if let Some(v) = v {
            q.push((k, v.clone()));
        }
    }
    let headers = page_headers("/api/scans", &page, &q);
    Ok((headers, Json(out)).into_response())
}

/// A listing's failure: a bad filter names its parameter (422).
pub fn filter_error(e: StoreFilterError) -> ApiError {
    match e {
        StoreFilterError::Filter(f) => {
            ApiError::validation(format!("query.{}", f.field), f.message)
        }
        StoreFilterError::Store(e) => ApiError::from_store(e),
    }
}

/// `X-Total-Count`, and `Link` to the next page when the listing goes on.
pub fn page_headers<T>(
    path: &str,
    page: &Page<T>,
    query: &[(&'static str, String)],
) -> axum::http::HeaderMap {
    use axum::http::HeaderValue;
    let mut h = axum::http::HeaderMap::new();
    if let Ok(v) = HeaderValue::from_str(&page.total.to_string()) {
        h.insert("x-total-count", v);
    }
    let next = page.offset + page.items.len() as u64;
    if !page.items.is_empty() && next < page.total {
        let mut pairs: Vec<String> = query
            .iter()
            .map(|(k, v)| format!("{k}={}", percent(v)))
            .collect();
        pairs.push(format!("limit={}", page.limit));
        pairs.push(format!("offset={next}"));
        let link = format!("<{path}?{}>; rel=\"next\"", pairs.join("&"));
        if let Ok(v) = HeaderValue::from_str(&link) {
            h.insert(header::LINK, v);
        }
    }
    h
}

/// Percent-encodes a query value (everything but unreserved characters).
fn percent(v: &str) -> String {
    let mut out = String::with_capacity(v.len());
    for b in v.bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.' | b'~') {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

#[utoipa::path(get, path = "/api/scans/{id}", tag = "scans",
    params(("id" = i64, Path, description = "Scan id")),
    responses((status = 200, body = ScanView), (status = 404, body = super::error::ErrorBody)))]
pub async fn get(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<ScanView>, ApiError> {
    let id = parse_id("scan", &id)?;
    let rec = record(&state, id).await?;
    Ok(Json(view(&state, rec).await))
}

async fn command(state: &AppState, c: RunCommand) -> Result<(), ApiError> {
    match &state.engine {
        Some(tx) => tx
            .send(c)
            .await
            .map_err(|_| ApiError::Unavailable("the run engine has stopped".into())),
        None => Err(ApiError::Unavailable(
            "no run engine: the device is not connected".into(),
        )),
    }
}

async fn after(state: &AppState, id: i64) -> Result<Json<ScanView>, ApiError> {
    // Give the engine a moment to act, so the answer usually shows the new state.
    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    let v = view(state, record(state, id).await?).await;
    state.events.publish(EventKind::Scan, &v);
    Ok(Json(v))
}

fn current(rec: &ScanRecord) -> Result<RunState, ApiError> {
    RunState::parse(&rec.state).ok_or_else(|| {
        ApiError::internal(format!("scan {} has unknown state {}", rec.id, rec.state))
    })
}

#[utoipa::path(post, path = "/api/scans/{id}/pause", tag = "scans",
    params(("id" = i64, Path, description = "Scan id")),
    responses((status = 200, body = ScanView), (status = 404, body = super::error::ErrorBody),
        (status = 409, body = super::error::ErrorBody)))]
pub async fn pause(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<ScanView>, ApiError> {
    let id = parse_id("scan", &id)?;
    let s = current(&record(&state, id).await?)?;
    if !matches!(s, RunState::Running | RunState::Suspended) {
        return Err(ApiError::Conflict(format!(
            "scan {id} is {s}; only a running scan can be paused"
        )));
    }
    command(&state, RunCommand::Pause(id)).await?;
    after(&state, id).await
}

#[utoipa::path(post, path = "/api/scans/{id}/resume", tag = "scans",
    params(("id" = i64, Path, description = "Scan id")),
    responses((status = 200, body = ScanView), (status = 404, body = super::error::ErrorBody),
        (status = 409, body = super::error::ErrorBody)))]
pub async fn resume(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<ScanView>, ApiError> {
    let id = parse_id("scan", &id)?;
    let s = current(&record(&state, id).await?)?;
    match s {
        RunState::Paused | RunState::Pausing | RunState::Suspended => {
            command(&state, RunCommand::Resume(id)).await?
        }
        // An aborted or failed scan continues as a new run of the same scan.
        RunState::Aborted | RunState::Failed => engine::continue_scan(&state.store, id)
            .await
            .map_err(|e| ApiError::Conflict(e.to_string()))?,
        other => {
            return Err(ApiError::Conflict(format!(
            "scan {id} is {other}; only a paused, suspended, aborted or failed scan can be resumed"
        )))
        }
    }
    after(&state, id).await
}

#[utoipa::path(post, path = "/api/scans/{id}/abort", tag = "scans",
    params(("id" = i64, Path, description = "Scan id")),
    request_body(content = Option<AbortBody>, description = "optional `{\"reason\": ...}`"),
    responses((status = 200, body = ScanView), (status = 404, body = super::error::ErrorBody),
        (status = 409, body = super::error::ErrorBody)))]
pub async fn abort(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    body: axum::body::Bytes,
) -> Result<Json<ScanView>, ApiError> {
    // The body is optional: none, or `{"reason": "..."}`.
    let body: AbortBody = if body.iter().all(|b| b.is_ascii_whitespace()) {
        AbortBody::default()
    } else {
        serde_json::from_slice(&body).map_err(|e| {
            if e.is_data() {
                ApiError::validation("reason", e.to_string())
            } else {
                ApiError::Malformed(format!("invalid JSON: {e}"))
            }
        })?
    };
    if let Some(r) = body.reason.as_deref() {
        crate::text::check_note("reason", r)?;
        if r.len() > MAX_REASON {
            return Err(ApiError::validation(
                "reason",
                format!("must be at most {MAX_REASON} characters"),
            ));
        }
    }
    let id = parse_id("scan", &id)?;
    let s = current(&record(&state, id).await?)?;
    if !s.can_go(RunState::Aborted) && !s.can_go(RunState::Stopping) {
        return Err(ApiError::Conflict(format!(
            "scan {id} is {s}; it cannot be aborted"
        )));
    }
    let reason = body
        .reason
        .filter(|r| !r.trim().is_empty())
        .unwrap_or_else(|| "aborted by the operator".into());
    command(&state, RunCommand::Abort { scan: id, reason }).await?;
    after(&state, id).await
}

#[utoipa::path(get, path = "/api/scans/{id}/interruptions", tag = "scans",
    params(("id" = i64, Path, description = "Scan id")),
    responses((status = 200, description = "interruptions of the scan, oldest first", body = [Object]),
        (status = 404, body = super::error::ErrorBody)))]
pub async fn interruptions(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<Vec<InterruptionRecord>>, ApiError> {
    let id = parse_id("scan", &id)?;
    record(&state, id).await?;
    Ok(Json(
        state.store.interruptions(id).await.map_err(store_error)?,
    ))
}

/// Exports the scan into a fresh temporary directory and reads the files back.
async fn exported(state: &AppState, id: i64) -> Result<Vec<(String, Vec<u8>)>, ApiError> {
    record(state, id).await?;
    let dir = tempfile::tempdir().map_err(ApiError::internal)?;
    crate::store::pabopto_io::export(&state.store, id, dir.path(), false)
        .await
        .map_err(|e| ApiError::Conflict(format!("scan {id} cannot be exported: {e}")))?;
    let mut files = Vec::new();
    let mut rd = tokio::fs::read_dir(dir.path())
        .await
        .map_err(ApiError::internal)?;
    while let Some(e) = rd.next_entry().await.map_err(ApiError::internal)? {
        let name = e.file_name().to_string_lossy().to_string();
        let bytes = tokio::fs::read(e.path())
            .await
            .map_err(ApiError::internal)?;
        files.push((name, bytes));
    }
    files.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(files)
}

/// File names the API serves: letters, digits, `.`, `_` and `-` only.
pub fn valid_file_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 200
        && !name.starts_with('.')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'))
}

#[utoipa::path(get, path = "/api/scans/{id}/files", tag = "scans",
    params(("id" = i64, Path, description = "Scan id")),
    responses((status = 200, body = [FileEntry]), (status = 404, body = super::error::ErrorBody)))]
pub async fn files(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<Vec<FileEntry>>, ApiError> {
    let id = parse_id("scan", &id)?;
    Ok(Json(
        exported(&state, id)
            .await?
            .into_iter()
            .map(|(name, b)| FileEntry {
                name,
                bytes: b.len() as u64,
            })
            .collect(),
    ))
}

#[utoipa::path(get, path = "/api/scans/{id}/files/{name}", tag = "scans",
    params(("id" = i64, Path, description = "Scan id"), ("name" = String, Path, description = "File name from /files")),
    responses((status = 200, description = "a pab-opto file", content_type = "text/plain"),
        (status = 404, body = super::error::ErrorBody)))]
pub async fn file(
    State(state): State<AppState>,
    ApiPath((id, name)): ApiPath<(String, String)>,
) -> Result<Response, ApiError> {
    let id = parse_id("scan", &id)?;
    if !valid_file_name(&name) {
        return Err(ApiError::NotFound(format!("no file {name:?}")));
    }
    let files = exported(&state, id).await?;
    let Some((_, bytes)) = files.into_iter().find(|(n, _)| *n == name) else {
        return Err(ApiError::NotFound(format!(
            "scan {id} has no file {name:?}"
        )));
    };
    Ok((
        [
            (
                header::CONTENT_TYPE,
                "text/plain; charset=utf-8".to_string(),
            ),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{name}\""),
            ),
        ],
        bytes,
    )
        .into_response())
}

/// The routes of scans.
pub fn router() -> axum::Router<super::AppState> {
    use axum::routing;
    axum::Router::new()
        .route("/api/scans", routing::post(create).get(list))
        .route("/api/scans/{id}", routing::get(get))
        .route("/api/scans/{id}/pause", routing::post(pause))
        .route("/api/scans/{id}/resume", routing::post(resume))
        .route("/api/scans/{id}/abort", routing::post(abort))
        .route("/api/scans/{id}/interruptions", routing::get(interruptions))
        .route("/api/scans/{id}/files", routing::get(files))
        .route("/api/scans/{id}/files/{name}", routing::get(file))
}

#[cfg(test)]
mod tests {
    use super::valid_file_name;

    #[test]
    fn file_names_cannot_escape() {
        assert!(valid_file_name("front-reflection_t30_p0.txt"));
        for bad in [
            "",
            "../etc/passwd",
            "a/b",
            ".hidden",
            "a\\b",
            "a b",
            "%2e%2e",
        ] {
            assert!(!valid_file_name(bad), "{bad}");
        }
    }
}
