//! Scan plans as data: what an operator asks the instrument to measure.
//!
//! A plan is plain serde data so that the same value arrives as JSON over the API and as TOML
//! from a file. It says *what* to measure (incident directions, hemispheres, sampling density,
//! peak refinement, detector settings), never *how*: the segments the detector sweeps are
//! derived from it by [`super::path`], and its cost by [`super::check`]. Parsing never
//! validates; [`super::validate`] does, so that every problem is reported at once with a field
//! path instead of stopping at the first.

use crate::bsdf::{Angles, Hemisphere};
use serde::{Deserialize, Serialize};
use thiserror::Error;
use utoipa::ToSchema;

/// A scan plan. The minimal JSON form is
/// `{"incident": [{"theta": 0, "phi": 0}], "hemispheres": ["reflection"], "path_spacing_deg": 3,
/// "step_deg": 0.2, "peak": null}`.
///
/// The OpenAPI document's `ScanPlan` schema is derived from these types (`ToSchema`), so it
/// lists exactly the keys the parser accepts; the ranges in it are the ones
/// [`super::validate`] enforces.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ScanPlan {
    /// Incident directions (toward the lamp, in the sample frame), degrees: a list of
    /// `{theta, phi}` or a `{theta: [...], phi: [...]}` grid. theta in [0, 90) for the front,
    /// (90, 180] for the back; phi in [0, 360).
    pub incident: IncidentSpec,
    /// Which hemispheres the detector sweeps for every incident direction (each at most once).
    #[schema(min_items = 1)]
    pub hemispheres: Vec<Hemisphere>,
    /// Polar spacing between neighbouring detector paths, degrees, in (0, 45] (pgII: ~3).
    #[schema(exclusive_minimum = 0.0, maximum = 45.0)]
    pub path_spacing_deg: f64,
    /// Arc length between samples along a path, degrees, in (0, 10] (pgII: ~0.2).
    #[schema(exclusive_minimum = 0.0, maximum = 10.0)]
    pub step_deg: f64,
    /// Dense rescan around the peaks found in the coarse pass; `null`/absent for none.
    #[serde(default)]
    pub peak: Option<PeakRefinement>,
    /// Detector settings (default: autorange, 1 ms).
    #[serde(default)]
    pub detector: DetectorSettings,
    /// Largest outgoing polar angle (from the detector side's normal) the coarse paths reach,
    /// degrees, in (0, 90). Samples beyond ~85 degrees are unreliable (REFERENCE §4), and
    /// exactly 90 is rejected by `pabopto2bsdf`, so the default stays below.
    #[serde(default = "default_theta_max")]
    #[schema(default = 85.0, exclusive_minimum = 0.0, exclusive_maximum = 90.0)]
    pub theta_out_max_deg: f64,
}

fn default_theta_max() -> f64 {
    85.0
}

/// Incident directions, either listed or as the product of theta and phi lists.
///
/// Serialised untagged (a list or a table). Deserialised by hand: serde's untagged enums
/// buffer the value and try each variant, so an error inside one (a text theta in the third
/// direction) would surface as "did not match any variant" at `incident`. The shape decides
/// the variant instead (a list is [`IncidentSpec::List`], a table [`IncidentSpec::Grid`]), and
/// the elements are read straight from the parser, so every error keeps its leaf path
/// (`incident[2].theta`, `incident.phi[1]`) and, in TOML, its line.
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
#[serde(untagged)]
pub enum IncidentSpec {
    /// Explicit directions, measured in this order.
    List(Vec<Angles>),
    /// Every theta with every phi, theta-major.
    Grid(IncidentGrid),
}

/// A theta x phi grid of incident directions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct IncidentGrid {
    /// Incident polar angles, degrees: [0, 90) front, (90, 180] back.
    #[schema(min_items = 1)]
    pub theta: Vec<f64>,
    /// Incident azimuths, degrees, in [0, 360).
    #[schema(min_items = 1)]
    pub phi: Vec<f64>,
}

impl<'de> Deserialize<'de> for IncidentSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Shape;
        impl<'de> serde::de::Visitor<'de> for Shape {
            type Value = IncidentSpec;

            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str(
                    "a list of {theta, phi} directions or a {theta = [...], phi = [...]} grid",
                )
            }

            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                seq: A,
            ) -> Result<Self::Value, A::Error> {
                Vec::<Angles>::deserialize(serde::de::value::SeqAccessDeserializer::new(seq))
                    .map(IncidentSpec::List)
            }

            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                map: A,
            ) -> Result<Self::Value, A::Error> {
                IncidentGrid::deserialize(serde::de::value::MapAccessDeserializer::new(map))
                    .map(IncidentSpec::Grid)
            }
        }
        d.deserialize_any(Shape)
    }
}

impl IncidentSpec {
    /// The incident directions in measurement order.
    pub fn directions(&self) -> Vec<Angles> {
        match self {
            IncidentSpec::List(v) => v.clone(),
            IncidentSpec::Grid(g) => g
                .theta
                .iter()
                .flat_map(|&t| g.phi.iter().map(move |&p| Angles::new(t, p)))
                .collect(),
        }
    }

    /// The field path of direction `index`'s theta or phi, for violations.
    pub fn field_of(&self, index: usize, which: &str) -> String {
        match self {
            IncidentSpec::List(_) => format!("incident[{index}].{which}"),
            IncidentSpec::Grid(g) => {
                let n_phi = g.phi.len().max(1);
                let i = if which == "theta" {
                    index / n_phi
                } else {
                    index % n_phi
                };
                format!("incident.{which}[{i}]")
            }
        }
    }
}

/// The dense patch around each peak: as the pgII does, after the coarse pass the detector
/// rescans a few degrees around the maximum at a finer step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PeakRefinement {
    /// Half width of the patch, degrees, in (0, 30].
    #[schema(exclusive_minimum = 0.0, maximum = 30.0)]
    pub radius_deg: f64,
    /// Row spacing and along-row spacing inside the patch, degrees, in (0, 10] and finer than
    /// `radius_deg`.
    #[schema(exclusive_minimum = 0.0, maximum = 10.0)]
    pub step_deg: f64,
}

/// How the detector is read.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct DetectorSettings {
    /// `"auto"` (autorange over ~7 decades) or a fixed range index below the detector's range
    /// count (`GET /api/device`).
    #[serde(default)]
    pub range: RangeSetting,
    /// Integration time per sample, milliseconds, in (0, 10000].
    #[serde(default = "default_integration_ms")]
    #[schema(default = 1.0, exclusive_minimum = 0.0, maximum = 10000.0)]
    pub integration_ms: f64,
}

fn default_integration_ms() -> f64 {
    1.0
}

impl Default for DetectorSettings {
    fn default() -> Self {
        DetectorSettings {
            range: RangeSetting::Auto,
            integration_ms: default_integration_ms(),
        }
    }
}

/// Detector range: autorange, or a fixed index.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RangeSetting {
    #[default]
    Auto,
    Fixed(u8),
}

impl Serialize for RangeSetting {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            RangeSetting::Auto => s.serialize_str("auto"),
            RangeSetting::Fixed(i) => s.serialize_u8(*i),
        }
    }
}

impl<'de> Deserialize<'de> for RangeSetting {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Name(String),
            Index(u8),
        }
        match Raw::deserialize(d)? {
            Raw::Name(n) if n.eq_ignore_ascii_case("auto") => Ok(RangeSetting::Auto),
            Raw::Name(n) => Err(serde::de::Error::custom(format!(
                "detector range must be \"auto\" or an index 0-255, got {n:?}"
            ))),
            Raw::Index(i) => Ok(RangeSetting::Fixed(i)),
        }
    }
}

// Hand-written schemas for the types whose serde form is custom or lives in the core.

impl utoipa::PartialSchema for RangeSetting {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{ObjectBuilder, OneOfBuilder, Type};
        OneOfBuilder::new()
            .item(
                ObjectBuilder::new()
                    .schema_type(Type::String)
                    .enum_values(Some(["auto"])),
            )
            .item(
                ObjectBuilder::new()
                    .schema_type(Type::Integer)
                    .minimum(Some(0))
                    .maximum(Some(255)),
            )
            .description(Some("`\"auto\"` or a fixed detector range index"))
            .default(Some(serde_json::json!("auto")))
            .into()
    }
}

impl ToSchema for RangeSetting {}

impl utoipa::PartialSchema for Angles {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{ObjectBuilder, Type};
        ObjectBuilder::new()
            .description(Some(
                "A direction in degrees: theta from the sample normal (+Z; above 90 is the \
                 back side), phi counter-clockwise from +X",
            ))
            .property("theta", ObjectBuilder::new().schema_type(Type::Number))
            .property("phi", ObjectBuilder::new().schema_type(Type::Number))
            .required("theta")
            .required("phi")
            .into()
    }
}

impl ToSchema for Angles {}

impl utoipa::PartialSchema for Hemisphere {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{ObjectBuilder, Type};
        ObjectBuilder::new()
            .schema_type(Type::String)
            .enum_values(Some(["reflection", "transmission"]))
            .into()
    }
}

impl ToSchema for Hemisphere {}

/// A plan could not be read at all (syntax or shape); field-level problems are
/// [`super::validate::Violation`]s instead.
#[derive(Debug, Error)]
pub enum PlanError {
    #[error("{origin}: not a valid JSON scan plan: {}{source}", at(.field))]
    Json {
        origin: String,
        /// Where in the plan, as a path like `incident[2].theta` (none for a syntax error
        /// before the first key).
        field: Option<String>,
        #[source]
        source: serde_json::Error,
    },
    #[error("{origin}: not a valid TOML scan plan: {}{source}", at(.field))]
    Toml {
        origin: String,
        /// As for JSON; TOML's own message adds the line and column.
        field: Option<String>,
        /// Boxed: TOML's error carries the source text and is large.
        #[source]
        source: Box<toml::de::Error>,
    },
}

/// `"incident[2].theta: "`, or nothing without a field.
fn at(field: &Option<String>) -> String {
    field.as_ref().map(|f| format!("{f}: ")).unwrap_or_default()
}

/// serde_path_to_error's path as a field path: `incident[2].theta`; `None` at the top level
/// and where the parser never got to read a key (`?`).
fn field_path(path: &serde_path_to_error::Path) -> Option<String> {
    let text = path.to_string();
    (!text.is_empty() && text != "." && !text.contains('?')).then_some(text)
}

impl PlanError {
    /// The field the error is about (`incident[2].theta`), when it is about one.
    pub fn field(&self) -> Option<&str> {
        match self {
            PlanError::Json { field, .. } | PlanError::Toml { field, .. } => field.as_deref(),
        }
    }
}

/// The text format a plan is written in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlanFormat {
    Json,
    Toml,
}

impl PlanFormat {
    /// Guesses from a file name (`.json` / `.toml`), else from the first non-blank character.
    pub fn detect(name: &str, text: &str) -> PlanFormat {
        let lower = name.to_ascii_lowercase();
        if lower.ends_with(".json") {
            PlanFormat::Json
        } else if lower.ends_with(".toml") {
            PlanFormat::Toml
        } else if text.trim_start().starts_with('{') {
            PlanFormat::Json
        } else {
            PlanFormat::Toml
        }
    }
}

impl ScanPlan {
    /// Parses plan text; `origin` (a file name, "request body") goes into error messages,
    /// with the field path of the value that does not fit (`incident[2].theta`).
    pub fn parse(text: &str, format: PlanFormat, origin: &str) -> Result<ScanPlan, PlanError> {
        let origin = origin.to_string();
        match format {
            PlanFormat::Json => {
                let mut de = serde_json::Deserializer::from_str(text);
                let plan: ScanPlan =
                    serde_path_to_error::deserialize(&mut de).map_err(|e| PlanError::Json {
                        origin: origin.clone(),
                        field: field_path(e.path()),
                        source: e.into_inner(),
                    })?;
                // Trailing text after the plan is as wrong as in serde_json::from_str.
                de.end().map_err(|source| PlanError::Json {
                    origin,
                    field: None,
                    source,
                })?;
                Ok(plan)
            }
            PlanFormat::Toml => {
                let de = toml::Deserializer::parse(text).map_err(|source| PlanError::Toml {
                    origin: origin.clone(),
                    field: None,
                    source: Box::new(source),
                })?;
                serde_path_to_error::deserialize(de).map_err(|e| PlanError::Toml {
                    origin,
                    field: field_path(e.path()),
                    source: Box::new(e.into_inner()),
                })
            }
        }
    }

    /// The plan as canonical JSON (what the store keeps with the scan).
    pub fn to_json(&self) -> String {
        // Serialising plain data with string keys cannot fail.
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Every incident direction paired with every hemisphere, in measurement order: the
    /// (incident, hemisphere) "blocks" that export writes as one file each.
    pub fn blocks(&self) -> Vec<(Angles, Hemisphere)> {
        self.incident
            .directions()
            .into_iter()
            .flat_map(|a| self.hemispheres.iter().map(move |&h| (a, h)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ISSUE_JSON: &str = r#"{"incident": [{"theta": 0, "phi": 0}, {"theta": 30, "phi": 0}],
        "hemispheres": ["reflection", "transmission"],
        "path_spacing_deg": 3.0, "step_deg": 0.2, "peak": {"radius_deg": 5.0, "step_deg": 0.1}}"#;

    #[test]
    fn issue_json_shape_parses() {
        let p = ScanPlan::parse(ISSUE_JSON, PlanFormat::Json, "t").unwrap();
        assert_eq!(p.incident.directions().len(), 2);
        assert_eq!(p.hemispheres.len(), 2);
        assert_eq!(p.peak.unwrap().radius_deg, 5.0);
        assert_eq!(p.detector.range, RangeSetting::Auto);
        let null_peak = ISSUE_JSON.replace(r#"{"radius_deg": 5.0, "step_deg": 0.1}"#, "null");
        let p = ScanPlan::parse(&null_peak, PlanFormat::Json, "t").unwrap();
        assert!(p.peak.is_none());
    }

    #[test]
    fn toml_grid_parses_and_json_round_trips() {
        let text = r#"
hemispheres = ["reflection"]
path_spacing_deg = 3.0
step_deg = 0.5
[incident]
theta = [0.0, 30.0, 150.0]
phi = [0.0, 90.0]
[detector]
range = 3
integration_ms = 2.0
"#;
        let p = ScanPlan::parse(text, PlanFormat::Toml, "t.toml").unwrap();
        let dirs = p.incident.directions();
        assert_eq!(dirs.len(), 6);
        assert_eq!(dirs[1], Angles::new(0.0, 90.0));
        assert_eq!(p.detector.range, RangeSetting::Fixed(3));
        assert_eq!(p.incident.field_of(5, "theta"), "incident.theta[2]");
        assert_eq!(p.incident.field_of(5, "phi"), "incident.phi[1]");
        let back = ScanPlan::parse(&p.to_json(), PlanFormat::Json, "j").unwrap();
        assert_eq!(back, p);
    }

    #[test]
    fn type_errors_in_the_incident_list_name_the_leaf() {
        let base = r#""hemispheres": ["reflection"], "path_spacing_deg": 3, "step_deg": 0.5"#;
        let cases = [
            (
                r#"[{"theta": 0, "phi": 0}, {"theta": 10, "phi": 0}, {"theta": "x", "phi": 0}]"#,
                "incident[2].theta",
            ),
            (r#"[{"theta": 0, "phi": 0}, {"theta": 10}]"#, "incident[1]"),
            (r#"{"theta": [0, 30], "phi": [0, true]}"#, "incident.phi[1]"),
            (r#"{"theta": [0], "phi": [0], "psi": [0]}"#, "incident.psi"),
            (r#""all of them""#, "incident"),
        ];
        for (incident, want) in cases {
            let text = format!(r#"{{"incident": {incident}, {base}}}"#);
            let e = ScanPlan::parse(&text, PlanFormat::Json, "p.json").unwrap_err();
            assert_eq!(e.field(), Some(want), "{incident}: {e}");
            assert!(
                e.to_string()
                    .starts_with(&format!("p.json: not a valid JSON scan plan: {want}: ")),
                "{e}"
            );
        }
        let e = ScanPlan::parse(
            &format!(r#"{{"incident": [{{"theta": 0, "phi": 0}}], {base}}} x"#),
            PlanFormat::Json,
            "p.json",
        )
        .unwrap_err();
        assert_eq!(e.field(), None, "{e}");

        let head = "hemispheres = [\"reflection\"]\npath_spacing_deg = 3.0\nstep_deg = 0.5\n";
        let list = format!(
            "{head}[[incident]]\ntheta = 0.0\nphi = 0.0\n[[incident]]\ntheta = 10.0\nphi = 0.0\n\
             [[incident]]\ntheta = \"steep\"\nphi = 0.0\n"
        );
        let e = ScanPlan::parse(&list, PlanFormat::Toml, "p.toml").unwrap_err();
        assert_eq!(e.field(), Some("incident[2].theta"), "{e}");
        // TOML's own text keeps the line of the offending value.
        assert!(e.to_string().contains("line 11"), "{e}");
        let grid = format!("{head}[incident]\ntheta = [0.0, \"x\"]\nphi = [0.0]\n");
        let e = ScanPlan::parse(&grid, PlanFormat::Toml, "p.toml").unwrap_err();
        assert_eq!(e.field(), Some("incident.theta[1]"), "{e}");
        let e = ScanPlan::parse(
            &format!("{head}[detector]\nrange = \"high\"\n"),
            PlanFormat::Toml,
            "p.toml",
        )
        .unwrap_err();
        assert_eq!(e.field(), Some("detector.range"), "{e}");
    }

    #[test]
    fn syntax_errors_name_the_origin() {
        let e = ScanPlan::parse("{\"incident\": 3}", PlanFormat::Json, "plan.json").unwrap_err();
        assert!(e.to_string().starts_with("plan.json:"), "{e}");
        let e = ScanPlan::parse("step_deg = ", PlanFormat::Toml, "p.toml").unwrap_err();
        assert!(e.to_string().contains("p.toml"), "{e}");
    }
}
