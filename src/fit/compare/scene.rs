//! What a scene needs from a BSDF model: the requirement a `goniod choose` picks against.
//!
//! A scene file is TOML (schema in the README, "Choosing a model for a scene"):
//!
//! ```toml
//! name = "south facade, June sun"
//! max_rel_rms = 0.25              # cosine-weighted relative RMS error
//! max_log_rms = 0.12              # RMS of log10((f_model + eps) / (f_ref + eps))
//! max_hemi_err = 0.02             # largest error in hemispherical R or T
//! max_bytes = 2_000_000           # storage of the model file
//! components = ["front-transmission", "front-reflection"]
//! incident = [{ theta = 30, phi = 0 }, { theta = 45, phi = 90 }]
//! incident_range = { theta = [0, 60], phi = [0, 360], step_deg = 10 }
//! ```
//!
//! Every key is optional; an absent requirement is not checked, absent `components` means
//! every measured component and absent incident directions mean the measured ones. Unknown
//! keys are refused (a typo must not silently drop a requirement), and every error names the
//! key. Components use goniod's names, where "front" means the source is on +Z.

use crate::bsdf::{Angles, Component, Dir};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A scene's requirements.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// Free-text label for reports.
    #[serde(default)]
    pub name: Option<String>,
    pub max_rel_rms: Option<f64>,
    pub max_log_rms: Option<f64>,
    pub max_hemi_err: Option<f64>,
    pub max_bytes: Option<u64>,
    /// goniod component names (`front-transmission`, ...).
    #[serde(default)]
    pub components: Option<Vec<String>>,
    /// Explicit incident directions.
    #[serde(default)]
    pub incident: Option<Vec<Angles>>,
    /// A theta x phi grid of incident directions.
    #[serde(default)]
    pub incident_range: Option<IncidentRange>,
}

/// A theta x phi grid of incident directions, degrees; both ends of each range included
/// (phi 360 is the same as 0 and is not repeated).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IncidentRange {
    pub theta: [f64; 2],
    #[serde(default = "full_phi")]
    pub phi: [f64; 2],
    #[serde(default = "default_step")]
    pub step_deg: f64,
}

fn full_phi() -> [f64; 2] {
    [0.0, 360.0]
}
fn default_step() -> f64 {
    10.0
}

/// Why a scene file was refused; every variant names the key.
#[derive(Debug, Error, PartialEq)]
pub enum SceneError {
    #[error("{file}: {message}")]
    Syntax { file: String, message: String },
    #[error("{file}: key `{key}`: {message}")]
    Key {
        file: String,
        key: String,
        message: String,
    },
}

/// Grid directions above this count are refused (a typo such as `step_deg = 0.01`).
pub const MAX_DIRECTIONS: usize = 20_000;

impl Scene {
    /// Parses and checks a scene file's text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Scene, SceneError> {
        let scene: Scene = toml::from_str(text).map_err(|e| SceneError::Syntax {
            file: file.to_string(),
            message: e.to_string().trim().replace('\n', " "),
        })?;
        scene.check(file)?;
        Ok(scene)
    }

    fn check(&self, file: &str) -> Result<(), SceneError> {
        let bad = |key: &str, message: String| SceneError::Key {
            file: file.to_string(),
            key: key.to_string(),
            message,
        };
        for (key, v) in [
            ("max_rel_rms", self.max_rel_rms),
            ("max_log_rms", self.max_log_rms),
            ("max_hemi_err", self.max_hemi_err),
        ] {
            if let Some(x) = v {
                if !(x.is_finite() && x >= 0.0) {
                    return Err(bad(key, format!("must be a number >= 0, got {x}")));
                }
            }
        }
        if let Some(cs) = &self.components {
            if cs.is_empty() {
                return Err(bad("components", "must name at least one component".into()));
            }
            for c in cs {
                if Component::from_name(c).is_none() {
                    return Err(bad(
                        "components",
                        format!(
                            "unknown component {c:?} (expected front-reflection, \
                             front-transmission, back-reflection or back-transmission)"
                        ),
                    ));
                }
            }
        }
        if let Some(inc) = &self.incident {
            for (k, a) in inc.iter().enumerate() {
                let key = format!("incident[{k}]");
                if !a.is_finite() || !(0.0..=180.0).contains(&a.theta) {
                    return Err(bad(&key, format!("theta must be in [0, 180], got {a}")));
                }
                if (a.theta - 90.0).abs() < 1e-9 {
                    return Err(bad(&key, "theta 90 is parallel to the surface".into()));
                }
            }
        }
        if let Some(r) = &self.incident_range {
            let [t0, t1] = r.theta;
            if !(t0.is_finite() && t1.is_finite() && 0.0 <= t0 && t0 <= t1 && t1 <= 180.0) {
                return Err(bad(
                    "incident_range.theta",
                    format!("must be [low, high] inside [0, 180], got [{t0}, {t1}]"),
                ));
            }
            if t0 < 90.0 && t1 > 90.0 {
                return Err(bad(
                    "incident_range.theta",
                    "must not cross 90 (give front and back ranges as two scenes)".into(),
                ));
            }
            let [p0, p1] = r.phi;
            if !(p0.is_finite() && p1.is_finite() && p0 <= p1 && p1 - p0 <= 360.0) {
                return Err(bad(
                    "incident_range.phi",
                    format!("must be [low, high] spanning at most 360, got [{p0}, {p1}]"),
                ));
            }
            if !(r.step_deg.is_finite() && r.step_deg > 0.0) {
                return Err(bad(
                    "incident_range.step_deg",
                    format!("must be > 0, got {}", r.step_deg),
                ));
            }
            let n = r.directions().len();
            if n > MAX_DIRECTIONS {
                return Err(bad(
                    "incident_range.step_deg",
                    format!("gives {n} directions, more than {MAX_DIRECTIONS}"),
                ));
            }
        }
        Ok(())
    }

    /// The scene's incident directions (explicit ones, then the grid); `None` when the
    /// scene names none (the measured directions are meant).
    pub fn incident_dirs(&self) -> Option<Vec<Dir>> {
        if self.incident.is_none() && self.incident_range.is_none() {
            return None;
        }
        let mut v: Vec<Dir> = self.incident.iter().flatten().map(|a| a.dir()).collect();
        if let Some(r) = &self.incident_range {
            v.extend(r.directions());
        }
        Some(v)
    }

    /// The scene's components; `None` when it names none (every measured one is meant).
    pub fn components(&self) -> Option<Vec<Component>> {
        self.components
            .as_ref()
            .map(|cs| cs.iter().filter_map(|c| Component::from_name(c)).collect())
    }
}

impl IncidentRange {
    /// The grid's directions; theta 0 (or 180) is one direction whatever the phi range, and
    /// theta 90 is skipped.
    pub fn directions(&self) -> Vec<Dir> {
        let mut out = Vec::new();
        let step = self.step_deg;
        if step.is_nan() || step <= 0.0 {
            return out;
        }
        let [t0, t1] = self.theta;
        let [p0, p1] = self.phi;
        let full = p1 - p0 >= 360.0 - 1e-9;
        let nt = ((t1 - t0) / step + 1e-9).floor() as usize;
        let np = ((p1 - p0) / step + 1e-9).floor() as usize;
        for a in 0..=nt.min(MAX_DIRECTIONS) {
            let theta = t0 + a as f64 * step;
            if (theta - 90.0).abs() < 1e-9 {
                continue;
            }
            if theta.abs() < 1e-9 || (theta - 180.0).abs() < 1e-9 {
                out.push(Angles::new(theta, 0.0).dir());
                continue;
            }
            for b in 0..=np.min(MAX_DIRECTIONS) {
                let phi = p0 + b as f64 * step;
                if full && b > 0 && (phi - p0) >= 360.0 - 1e-9 {
                    continue;
                }
                out.push(Angles::new(theta, phi).dir());
            }
            if out.len() > MAX_DIRECTIONS + 1 {
                break;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_scene_parses() {
        let s = Scene::parse(
            r#"
name = "facade"
max_rel_rms = 0.2
max_log_rms = 0.1
max_hemi_err = 0.02
max_bytes = 1000000
components = ["front-transmission"]
incident = [{ theta = 30, phi = 0 }]
incident_range = { theta = [0, 60], phi = [0, 360], step_deg = 30 }
"#,
            "s.toml",
        )
        .unwrap();
        let d = s.incident_dirs().unwrap();
        // 1 explicit + theta 0 (one) + theta 30 and 60 at phi 0, 30, ..., 330 (12 each).
        assert_eq!(d.len(), 1 + 1 + 24);
        assert_eq!(s.components().unwrap().len(), 1);
    }

    #[test]
    fn unknown_and_bad_keys_are_named() {
        let e = Scene::parse("max_rel_rsm = 0.2\n", "s.toml").unwrap_err();
        assert!(e.to_string().contains("max_rel_rsm"), "{e}");
        let e = Scene::parse("components = [\"front-transmision\"]\n", "s.toml").unwrap_err();
        assert!(e.to_string().contains("components"), "{e}");
        let e = Scene::parse(
            "incident_range = { theta = [0, 60], step_deg = 0 }\n",
            "s.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("incident_range.step_deg"), "{e}");
        let e = Scene::parse("incident = [{ theta = 90, phi = 0 }]\n", "s.toml").unwrap_err();
        assert!(e.to_string().contains("incident[0]"), "{e}");
        let e = Scene::parse("max_log_rms = -1\n", "s.toml").unwrap_err();
        assert!(e.to_string().contains("max_log_rms"), "{e}");
        let e = Scene::parse(
            "incident_range = { theta = [0, 60], colour = 1 }\n",
            "s.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("colour"), "{e}");
    }

    #[test]
    fn empty_scene_means_measured_everything() {
        let s = Scene::parse("", "s.toml").unwrap();
        assert!(s.incident_dirs().is_none());
        assert!(s.components().is_none());
    }
}
