//! `POST /api/plans/parse`: plan text (TOML or JSON, as `goniod plan check FILE` reads it) to
//! the JSON plan the other endpoints take.
//!
//! The console lets an operator paste a plan file. Parsing it here, with the same parser as the
//! command line, means a pasted TOML plan means exactly what the file would, and a syntax error
//! comes back with the line and column the TOML/JSON parser reports. Nothing is stored or
//! checked: validation and costing stay with `POST /api/plans/check`.

use super::error::{ApiError, ApiQuery};
use crate::acquisition::plan::{PlanFormat, ScanPlan};
use axum::Json;
use serde::Deserialize;
use utoipa::IntoParams;

/// Query of `POST /api/plans/parse`.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ParseQuery {
    /// `toml` or `json`; when absent, JSON if the text starts with `{`, else TOML.
    #[serde(default)]
    pub format: Option<String>,
}

fn format_of(q: &ParseQuery, text: &str) -> Result<PlanFormat, ApiError> {
    match q.format.as_deref().map(str::to_ascii_lowercase).as_deref() {
        None | Some("") => Ok(PlanFormat::detect("", text)),
        Some("toml") => Ok(PlanFormat::Toml),
        Some("json") => Ok(PlanFormat::Json),
        Some(other) => Err(ApiError::validation(
            "format",
            format!("must be \"toml\" or \"json\", got {other:?}"),
        )),
    }
}

/// Parses the body; the answer is the plan as JSON.
pub fn parse_text(q: &ParseQuery, body: &[u8]) -> Result<ScanPlan, ApiError> {
    let text = std::str::from_utf8(body)
        .map_err(|e| ApiError::Malformed(format!("plan text is not UTF-8: {e}")))?;
    if text.trim().is_empty() {
        return Err(ApiError::validation("plan", "the plan text is empty"));
    }
    let format = format_of(q, text)?;
    // The field is the leaf the parser stopped at (`incident[2].theta`), else the text itself.
    ScanPlan::parse(text, format, "plan").map_err(|e| ApiError::Validation {
        field: Some(e.field().unwrap_or("plan").to_string()),
        message: e.to_string(),
    })
}

#[utoipa::path(post, path = "/api/plans/parse", tag = "plans", params(ParseQuery),
    request_body(content = String, description = "Plan text, TOML or JSON", content_type = "text/plain"),
    responses((status = 200, description = "The plan as JSON (the body `POST /api/plans/check` takes)", body = ScanPlan),
        (status = 400, body = super::error::ErrorBody), (status = 422, body = super::error::ErrorBody)))]
pub async fn parse_plan(
    ApiQuery(q): ApiQuery<ParseQuery>,
    body: axum::body::Bytes,
) -> Result<Json<ScanPlan>, ApiError> {
    Ok(Json(parse_text(&q, &body)?))
}

/// The routes of plan text parsing.
pub fn router() -> axum::Router<super::AppState> {
    use axum::routing;
    axum::Router::new().route("/api/plans/parse", routing::post(parse_plan))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn q(f: Option<&str>) -> ParseQuery {
        ParseQuery {
            format: f.map(str::to_string),
        }
    }

    #[test]
    fn toml_and_json_give_the_same_plan() {
        let toml = "hemispheres = [\"reflection\"]\npath_spacing_deg = 6.0\nstep_deg = 0.5\n\
                    [[incident]]\ntheta = 0.0\nphi = 0.0\n";
        let json = r#"{"incident": [{"theta": 0, "phi": 0}], "hemispheres": ["reflection"],
            "path_spacing_deg": 6, "step_deg": 0.5}"#;
        let a = parse_text(&q(None), toml.as_bytes()).unwrap();
        let b = parse_text(&q(None), json.as_bytes()).unwrap();
        assert_eq!(a, b);
        assert_eq!(parse_text(&q(Some("TOML")), toml.as_bytes()).unwrap(), a);
    }

    #[test]
    fn errors_say_where() {
        let e = parse_text(&q(Some("toml")), b"step_deg = \n").unwrap_err();
        let ApiError::Validation { message, field } = e else {
            panic!("not a validation error")
        };
        assert_eq!(field.as_deref(), Some("plan"));
        assert!(message.contains("line 1"), "{message}");
        // A type error inside the incident list names its leaf, in TOML and in JSON.
        let toml = "hemispheres = [\"reflection\"]\npath_spacing_deg = 6.0\nstep_deg = 0.5\n\
                    [[incident]]\ntheta = 0.0\nphi = 0.0\n[[incident]]\ntheta = \"steep\"\nphi = 0.0\n";
        let e = parse_text(&q(None), toml.as_bytes()).unwrap_err();
        let ApiError::Validation { message, field } = e else {
            panic!("not a validation error")
        };
        assert_eq!(field.as_deref(), Some("incident[1].theta"), "{message}");
        assert!(message.contains("line 8"), "{message}");
        let json = r#"{"incident": {"theta": [0, 30], "phi": [0, "x"]}, "hemispheres": ["reflection"],
            "path_spacing_deg": 6, "step_deg": 0.5}"#;
        let e = parse_text(&q(None), json.as_bytes()).unwrap_err();
        let ApiError::Validation { field, .. } = e else {
            panic!("not a validation error")
        };
        assert_eq!(field.as_deref(), Some("incident.phi[1]"));
        assert!(matches!(
            parse_text(&q(Some("yaml")), b"x"),
            Err(ApiError::Validation { .. })
        ));
        assert!(matches!(
            parse_text(&q(None), b"  \n"),
            Err(ApiError::Validation { .. })
        ));
        assert!(matches!(
            parse_text(&q(None), &[0xff, 0xfe]),
            Err(ApiError::Malformed(_))
        ));
    }
}
