//! `GET /api/scans/{id}/samples?since=N`: the stored samples of a scan, segment by segment, in a
//! compact JSON form for live plots.
//!
//! The console's hemisphere plot follows a running scan: on every `scan` event it asks for the
//! segments committed since the last one it has. Segments are the store's checkpoint unit, so
//! `since` is a segment index and a client never sees half a segment. Values are rounded to what
//! a plot can show (angles to 0.01 degree, BSDF to 4 significant digits), which keeps a
//! 100,000-sample scan to a few megabytes of JSON; exact values are in the pab-opto export.
//! Samples the head shadowed (`FLAG_BLIND`) and non-finite values are left out: they are not
//! measurements.

use super::error::{ApiError, ApiPath, ApiQuery};
use super::scans::parse_id;
use super::AppState;
use crate::bsdf::Angles;
use crate::store::codec::FLAG_BLIND;
use axum::extract::State;
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

/// Samples per answer unless `max` says otherwise.
const DEFAULT_MAX: usize = 20_000;
/// Upper bound of `max`, so one request cannot make the daemon build a huge body.
const LIMIT_MAX: usize = 200_000;
/// Segments read from the database per query round.
const ROUND: i64 = 64;

/// Query of `GET /api/scans/{id}/samples`.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct SamplesQuery {
    /// First segment index to return (the `next` of the previous answer); default 0.
    #[serde(default)]
    pub since: u32,
    /// Most samples to return (default 20000, at most 200000); at least one whole segment is
    /// returned whatever its size.
    #[serde(default)]
    pub max: Option<usize>,
}

/// One segment's samples as parallel arrays.
#[derive(Debug, Serialize, ToSchema)]
pub struct SegmentSamples {
    pub seg: u32,
    /// Index of the (incident direction, hemisphere) block.
    pub block: u32,
    /// `coarse` or `peak`.
    pub pass: String,
    #[schema(value_type = Object)]
    pub incident: Angles,
    /// `reflection` or `transmission`.
    pub hemisphere: String,
    /// Outgoing polar angles, degrees (RADIANCE convention: above 90 is the back side).
    pub theta: Vec<f64>,
    /// Outgoing azimuths, degrees.
    pub phi: Vec<f64>,
    /// Calibrated BSDF, 1/sr.
    pub bsdf: Vec<f64>,
}

/// `GET /api/scans/{id}/samples` body.
#[derive(Debug, Serialize, ToSchema)]
pub struct SamplesPage {
    pub scan: i64,
    /// The `since` to ask with next time.
    pub next: u32,
    /// True when more committed segments are waiting (the answer hit `max`).
    pub more: bool,
    pub segments: Vec<SegmentSamples>,
}

fn round_to(x: f64, step: f64) -> f64 {
    (x / step).round() * step
}

/// Four significant digits; the shortest decimal that prints is then short too.
fn significant4(x: f64) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return 0.0;
    }
    format!("{x:.3e}").parse().unwrap_or(x)
}

#[utoipa::path(get, path = "/api/scans/{id}/samples", tag = "scans",
    params(("id" = i64, Path, description = "Scan id"), SamplesQuery),
    responses((status = 200, body = SamplesPage), (status = 404, body = super::error::ErrorBody)))]
pub async fn samples(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiQuery(q): ApiQuery<SamplesQuery>,
) -> Result<Json<SamplesPage>, ApiError> {
    let id = parse_id("scan", &id)?;
    state.store.scan(id).await.map_err(ApiError::from_store)?;
    let max = q.max.unwrap_or(DEFAULT_MAX).clamp(1, LIMIT_MAX);
    let mut page = SamplesPage {
        scan: id,
        next: q.since,
        more: false,
        segments: Vec::new(),
    };
    let mut count = 0usize;
    'rounds: loop {
        let segs = state
            .store
            .segments_from(id, page.next, ROUND)
            .await
            .map_err(ApiError::from_store)?;
        let n_rows = segs.len();
        for r in segs {
            let seg = r.seg_index;
            let kept: Vec<_> = r
                .samples
                .iter()
                .filter(|s| s.flags & FLAG_BLIND == 0 && s.bsdf.is_finite())
                .collect();
            if !page.segments.is_empty() && count + kept.len() > max {
                page.more = true;
                break 'rounds;
            }
            count += kept.len();
            page.segments.push(SegmentSamples {
                seg,
                block: r.block,
                pass: r.pass.clone(),
                incident: r.incident,
                hemisphere: r.hemisphere.as_str().to_string(),
                theta: kept
                    .iter()
                    .map(|s| round_to(s.outgoing.theta, 0.01))
                    .collect(),
                phi: kept
                    .iter()
                    .map(|s| round_to(s.outgoing.phi, 0.01))
                    .collect(),
                bsdf: kept.iter().map(|s| significant4(s.bsdf)).collect(),
            });
            page.next = seg.saturating_add(1);
            if count >= max {
                // Is anything left? The next round answers; say so only if it exists.
                page.more = state
                    .store
                    .has_segment_from(id, page.next)
                    .await
                    .map_err(ApiError::from_store)?;
                break 'rounds;
            }
        }
        if (n_rows as i64) < ROUND {
            break;
        }
    }
    Ok(Json(page))
}

/// The routes of a scan's samples.
pub fn router() -> axum::Router<super::AppState> {
    use axum::routing;
    axum::Router::new().route("/api/scans/{id}/samples", routing::get(samples))
}

#[cfg(test)]
mod tests {
    use super::{round_to, significant4};

    #[test]
    fn rounding_keeps_what_a_plot_shows() {
        assert_eq!(significant4(0.000123456), 0.0001235);
        assert_eq!(significant4(12346.0), 12350.0);
        assert_eq!(significant4(-0.5), -0.5);
        assert_eq!(significant4(0.0), 0.0);
        assert_eq!(significant4(f64::INFINITY), 0.0);
        assert!((round_to(12.3456, 0.01) - 12.35).abs() < 1e-12);
    }
}
