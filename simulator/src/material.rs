//! Materials the simulator measures: the *true* BSDF behind a simulated scan.
//!
//! A material is a Walter parameter set, an LBNL XML file (evaluated by the core), an analytic
//! redirecting lobe, or a weighted sum of these. It implements [`goniod::bsdf::Bsdf`], so tests
//! and fits can score a model against the exact BSDF a preset stands for
//! (`gonio_sim::material::preset("redirecting-film")`).
//!
//! Material files are JSON or TOML with a `type` tag, e.g.
//! `{"type": "lobe", "peak_weight": 0.6, "width_deg": 5, "tilt_deg": 30}`.

use goniod::bsdf::geom::{Component, Dir, Hemisphere, Side};
use goniod::bsdf::walter::{WalterModel, WalterParams};
use goniod::bsdf::Bsdf;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::path::Path;
use std::sync::Arc;

/// Why a material could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum MaterialError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {detail}")]
    Parse { path: String, detail: String },
    #[error("unknown preset {0:?} (known: {known})", known = PRESET_NAMES.join(", "))]
    UnknownPreset(String),
}

/// A Gaussian lobe around the reversed incident vector rotated by `tilt_deg` about +X.
///
/// With tilt 0 it is a straight-through (transmission) peak; a tilt moves the peak up or down
/// out of the plane of incidence for every incident azimuth, which no isotropic model
/// (Walter's included) can represent: a daylight-redirecting film.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RedirectingLobe {
    /// Fraction of the incident flux the lobe carries (for a narrow lobe away from grazing).
    pub peak_weight: f64,
    /// Gaussian standard deviation of the lobe, degrees.
    pub width_deg: f64,
    /// Rotation of the lobe centre about +X, degrees.
    pub tilt_deg: f64,
}

impl RedirectingLobe {
    /// The lobe's centre direction for `incident`.
    pub fn centre(&self, incident: Dir) -> Dir {
        let r = glam::DMat3::from_rotation_x(self.tilt_deg.to_radians());
        Dir::new(r * incident.reversed().vec()).unwrap_or(incident.reversed())
    }

    fn eval(&self, incident: Dir, outgoing: Dir) -> f64 {
        let c = self.centre(incident);
        let s = self.width_deg.to_radians();
        if s <= 0.0 {
            return 0.0;
        }
        let a = outgoing.angle_to(c);
        if a > 8.0 * s {
            return 0.0;
        }
        // ∫ f |cos θo| dω ≈ peak · |c.z| · 2πσ² for a narrow lobe: normalise to the weight.
        let cz = c.z().abs().max(0.05);
        let peak = self.peak_weight / (2.0 * PI * s * s * cz);
        peak * (-0.5 * (a / s).powi(2)).exp()
    }
}

/// A material as a file describes it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum MaterialSpec {
    /// One Walter parameter set for both sides (`WalterModel::both_sides`).
    Walter(WalterParams),
    /// A full `WalterModel` with separate front/back sets.
    #[serde(rename = "walter-model")]
    WalterModel(WalterModel),
    Lobe(RedirectingLobe),
    /// An LBNL XML file, relative paths resolved against the material file's directory.
    Xml {
        path: String,
    },
    /// Weighted sum of parts.
    Sum {
        parts: Vec<WeightedSpec>,
    },
}

/// One term of a sum.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WeightedSpec {
    pub weight: f64,
    pub material: MaterialSpec,
}

/// A ready-to-evaluate material.
#[derive(Clone)]
pub enum Material {
    Walter(WalterModel),
    Lobe(RedirectingLobe),
    /// A BSDF the core read from a file (LBNL XML).
    Loaded(Arc<dyn Bsdf>, String),
    Sum(Vec<(f64, Material)>),
}

impl std::fmt::Debug for Material {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.describe())
    }
}

impl Material {
    /// Builds a material from its description; `base` resolves relative XML paths.
    pub fn from_spec(spec: &MaterialSpec, base: &Path) -> Result<Material, MaterialError> {
        Ok(match spec {
            MaterialSpec::Walter(p) => {
                p.validate().map_err(|d| MaterialError::Parse {
                    path: base.display().to_string(),
                    detail: d,
                })?;
                Material::Walter(WalterModel::both_sides(*p))
            }
            MaterialSpec::WalterModel(m) => Material::Walter(m.clone()),
            MaterialSpec::Lobe(l) => {
                let ok = l.width_deg > 0.0
                    && l.width_deg.is_finite()
                    && l.peak_weight.is_finite()
                    && l.tilt_deg.is_finite();
                if !ok {
                    return Err(MaterialError::Parse {
                        path: base.display().to_string(),
                        detail: "lobe: width_deg must be > 0 and all fields finite".into(),
                    });
                }
                Material::Lobe(*l)
            }
            MaterialSpec::Xml { path } => load_xml(&base.join(path))?,
            MaterialSpec::Sum { parts } => Material::Sum(
                parts
                    .iter()
                    .map(|p| Ok((p.weight, Material::from_spec(&p.material, base)?)))
                    .collect::<Result<_, MaterialError>>()?,
            ),
        })
    }

    /// Loads a material file: `.json`, `.toml` (a [`MaterialSpec`]) or `.xml` (LBNL).
    pub fn load(path: &Path) -> Result<Material, MaterialError> {
        let name = path.display().to_string();
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        if ext == "xml" {
            return load_xml(path);
        }
        let text = std::fs::read_to_string(path).map_err(|source| MaterialError::Io {
            path: name.clone(),
            source,
        })?;
        let spec = parse_spec(&text, &ext).map_err(|detail| MaterialError::Parse {
            path: name.clone(),
            detail,
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        Material::from_spec(&spec, base)
    }
}

/// Parses a JSON (`ext == "json"`) or TOML material description.
pub fn parse_spec(text: &str, ext: &str) -> Result<MaterialSpec, String> {
    if ext == "json" {
        serde_json::from_str(text).map_err(|e| e.to_string())
    } else {
        toml::from_str(text).map_err(|e| e.to_string())
    }
}

fn load_xml(path: &Path) -> Result<Material, MaterialError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| MaterialError::Io {
        path: name.clone(),
        source,
    })?;
    xml_bsdf(&text, &name)
        .map(|b| Material::Loaded(b, name.clone()))
        .map_err(|detail| MaterialError::Parse { path: name, detail })
}

/// The core's LBNL XML reader (Klems or tensor tree, evaluated by the core). Kept behind one
/// function so the simulator does not depend on the reader's internals.
fn xml_bsdf(text: &str, name: &str) -> Result<Arc<dyn Bsdf>, String> {
    goniod::formats::xml::read(text, name)
        .map(|b| Arc::new(b) as Arc<dyn Bsdf>)
        .map_err(|e| e.to_string())
}

impl Bsdf for Material {
    fn eval(&self, incident: Dir, outgoing: Dir) -> f64 {
        match self {
            Material::Walter(m) => m.eval(incident, outgoing),
            Material::Lobe(l) => l.eval(incident, outgoing),
            Material::Loaded(b, _) => b.eval(incident, outgoing),
            Material::Sum(parts) => parts
                .iter()
                .map(|(w, m)| w * m.eval(incident, outgoing))
                .sum(),
        }
    }

    fn components(&self) -> Vec<Component> {
        match self {
            Material::Walter(m) => m.components(),
            Material::Loaded(b, _) => b.components(),
            Material::Lobe(_) => vec![
                Component::new(Side::Front, Hemisphere::Transmission),
                Component::new(Side::Back, Hemisphere::Transmission),
            ],
            Material::Sum(parts) => {
                let mut v: Vec<Component> =
                    parts.iter().flat_map(|(_, m)| m.components()).collect();
                v.sort();
                v.dedup();
                v
            }
        }
    }

    fn describe(&self) -> String {
        match self {
            Material::Walter(_) => "Walter et al. 2007 material".into(),
            Material::Lobe(l) => format!(
                "redirecting lobe (weight {}, width {} deg, tilt {} deg)",
                l.peak_weight, l.width_deg, l.tilt_deg
            ),
            Material::Loaded(b, p) => format!("{} from {p}", b.describe()),
            Material::Sum(parts) => format!(
                "sum of {}",
                parts
                    .iter()
                    .map(|(w, m)| format!("{w} x {}", m.describe()))
                    .collect::<Vec<_>>()
                    .join(" + ")
            ),
        }
    }
}

/// Names of the compiled-in presets (also files in `simulator/materials/`).
pub const PRESET_NAMES: [&str; 5] = [
    "diffuse-paper",
    "frosted-glass",
    "clear-glass",
    "redirecting-film",
    "mirror",
];

/// The preset's file text (TOML), compiled in from `simulator/materials/`.
pub fn preset_text(name: &str) -> Option<&'static str> {
    Some(match name {
        "diffuse-paper" => include_str!("../materials/diffuse-paper.toml"),
        "frosted-glass" => include_str!("../materials/frosted-glass.toml"),
        "clear-glass" => include_str!("../materials/clear-glass.toml"),
        "redirecting-film" => include_str!("../materials/redirecting-film.toml"),
        "mirror" => include_str!("../materials/mirror.toml"),
        _ => return None,
    })
}

/// A named preset material: the true BSDF the simulator measures.
pub fn preset(name: &str) -> Result<Material, MaterialError> {
    let text = preset_text(name).ok_or_else(|| MaterialError::UnknownPreset(name.into()))?;
    let spec = parse_spec(text, "toml").map_err(|detail| MaterialError::Parse {
        path: format!("preset {name}"),
        detail,
    })?;
    Material::from_spec(&spec, Path::new("."))
}

/// A preset name, or a path to a material file.
pub fn resolve(name_or_path: &str) -> Result<Material, MaterialError> {
    if preset_text(name_or_path).is_some() {
        preset(name_or_path)
    } else {
        Material::load(Path::new(name_or_path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use goniod::bsdf::geom::Angles;

    #[test]
    fn every_preset_loads_and_conserves_energy() {
        for name in PRESET_NAMES {
            let m = preset(name).unwrap();
            let i = Angles::new(30.0, 0.0).dir();
            let r = m.hemispherical(i, Hemisphere::Reflection);
            let t = m.hemispherical(i, Hemisphere::Transmission);
            assert!(r >= 0.0 && t >= 0.0, "{name}: {r} {t}");
            assert!(r + t < 1.05, "{name}: R {r} + T {t} > 1");
            assert!(r + t > 0.05, "{name}: R {r} + T {t} suspiciously dark");
        }
    }

    #[test]
    fn lobe_peaks_at_the_tilted_reversed_incident_vector() {
        let l = RedirectingLobe {
            peak_weight: 0.5,
            width_deg: 3.0,
            tilt_deg: 20.0,
        };
        let i = Angles::new(40.0, 90.0).dir();
        let c = l.centre(i);
        let at = l.eval(i, c);
        let off = l.eval(i, Angles::new(c.angles().theta + 3.0, c.angles().phi).dir());
        assert!(at > 0.0 && off < at * 0.7);
        // Anisotropic: rotating the incident azimuth does not rotate the lobe with it.
        let i2 = Angles::new(40.0, 0.0).dir();
        let c2 = l.centre(i2).rotated_z(90f64.to_radians());
        assert!(c2.angle_to(c) > 0.1);
    }

    #[test]
    fn xml_materials_load_through_the_core_reader_and_errors_name_the_file() {
        let dir = std::env::temp_dir().join(format!("gonio-sim-xml-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bad = dir.join("broken.xml");
        std::fs::write(&bad, "<WindowElement><Optical>").unwrap();
        let e = Material::load(&bad).unwrap_err().to_string();
        assert!(e.contains("broken.xml"), "{e}");
        let spec = dir.join("m.json");
        std::fs::write(&spec, r#"{"type":"xml","path":"missing.xml"}"#).unwrap();
        let e = Material::load(&spec).unwrap_err().to_string();
        assert!(e.contains("missing.xml"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn material_files_parse_and_bad_ones_name_the_problem() {
        let spec = parse_spec(
            r#"{"type":"sum","parts":[{"weight":1.0,"material":{"type":"lobe","peak_weight":0.3,"width_deg":4,"tilt_deg":0}}]}"#,
            "json",
        )
        .unwrap();
        assert!(Material::from_spec(&spec, Path::new(".")).is_ok());
        let bad = parse_spec(r#"type = "lobe""#, "toml").unwrap_err();
        assert!(bad.contains("peak_weight"), "{bad}");
    }
}
