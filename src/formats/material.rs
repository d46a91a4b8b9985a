//! Material description files: the *true* BSDF behind a simulated scan.
//!
//! A material is a Walter parameter set, an LBNL XML file, an analytic redirecting lobe
//! ([`crate::bsdf::redirecting`]), or a weighted sum of these. The simulator measures it, and
//! goniod scores models against it (`goniod score`, `goniod compare --truth`), so both read it
//! here, in the core, and cannot disagree about what a preset is.
//!
//! Files are JSON or TOML with a `type` tag, e.g.
//! `{"type": "lobe", "peak_weight": 0.6, "width_deg": 5, "tilt_deg": 30}`. The presets
//! (`config/materials/*.toml`) are compiled in. This module does no I/O: a material that
//! names an XML file gets it through the caller's `load` function, which reads the file.

use crate::bsdf::geom::{Component, Dir, Hemisphere, Side};
use crate::bsdf::redirecting::RedirectingLobe;
use crate::bsdf::walter::{WalterModel, WalterParams};
use crate::bsdf::Bsdf;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Why a material could not be built.
#[derive(Debug, thiserror::Error)]
pub enum MaterialError {
    #[error("{path}: cannot read: {detail}")]
    Io { path: String, detail: String },
    #[error("{path}: {detail}")]
    Parse { path: String, detail: String },
    #[error("unknown material preset {0:?} (known: {known})", known = PRESET_NAMES.join(", "))]
    UnknownPreset(String),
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
    /// A BSDF read from a file (LBNL XML), with the file's name.
    Loaded(Arc<dyn Bsdf>, String),
    Sum(Vec<(f64, Material)>),
}

impl std::fmt::Debug for Material {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.describe())
    }
}

/// Reads the file a material names (an XML path as written in the spec) and returns its
/// text and display name; the shell supplies it.
pub type LoadFile<'a> = dyn FnMut(&str) -> Result<(String, String), MaterialError> + 'a;

impl Material {
    /// Builds a material from its description. `name` labels errors; `load` fetches any XML
    /// file the spec names.
    pub fn from_spec(
        spec: &MaterialSpec,
        name: &str,
        load: &mut LoadFile<'_>,
    ) -> Result<Material, MaterialError> {
        let parse = |detail: String| MaterialError::Parse {
            path: name.to_string(),
            detail,
        };
        Ok(match spec {
            MaterialSpec::Walter(p) => {
                p.validate().map_err(parse)?;
                Material::Walter(WalterModel::both_sides(*p))
            }
            MaterialSpec::WalterModel(m) => Material::Walter(m.clone()),
            MaterialSpec::Lobe(l) => {
                l.validate().map_err(parse)?;
                Material::Lobe(*l)
            }
            MaterialSpec::Xml { path } => {
                let (text, file) = load(path)?;
                Material::from_xml(&text, &file)?
            }
            MaterialSpec::Sum { parts } => Material::Sum(
                parts
                    .iter()
                    .map(|p| {
                        if !p.weight.is_finite() {
                            return Err(parse(format!("sum: weight {} is not finite", p.weight)));
                        }
                        Ok((p.weight, Material::from_spec(&p.material, name, load)?))
                    })
                    .collect::<Result<_, MaterialError>>()?,
            ),
        })
    }

    /// An LBNL XML BSDF (Klems or tensor tree) as a material; `name` is the file's name.
    pub fn from_xml(text: &str, name: &str) -> Result<Material, MaterialError> {
        crate::formats::xml::read(text, name)
            .map(|b| Material::Loaded(Arc::new(b), name.to_string()))
            .map_err(|e| MaterialError::Parse {
                path: name.to_string(),
                detail: e.to_string(),
            })
    }

    /// A material file's text: `ext` is `"json"`, `"toml"` or `"xml"` (LBNL).
    pub fn from_text(
        text: &str,
        ext: &str,
        name: &str,
        load: &mut LoadFile<'_>,
    ) -> Result<Material, MaterialError> {
        if ext.eq_ignore_ascii_case("xml") {
            return Material::from_xml(text, name);
        }
        let spec = parse_spec(text, ext).map_err(|detail| MaterialError::Parse {
            path: name.to_string(),
            detail,
        })?;
        Material::from_spec(&spec, name, load)
    }
}

/// Parses a JSON (`ext == "json"`) or TOML material description.
pub fn parse_spec(text: &str, ext: &str) -> Result<MaterialSpec, String> {
    if ext.eq_ignore_ascii_case("json") {
        serde_json::from_str(text).map_err(|e| e.to_string())
    } else {
        toml::from_str(text).map_err(|e| e.to_string())
    }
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

/// Names of the compiled-in presets (files in `config/materials/`).
pub const PRESET_NAMES: [&str; 5] = [
    "diffuse-paper",
    "frosted-glass",
    "clear-glass",
    "redirecting-film",
    "mirror",
];

/// The preset's file text (TOML), compiled in from `config/materials/`.
pub fn preset_text(name: &str) -> Option<&'static str> {
    Some(match name {
        "diffuse-paper" => include_str!("../../config/materials/diffuse-paper.toml"),
        "frosted-glass" => include_str!("../../config/materials/frosted-glass.toml"),
        "clear-glass" => include_str!("../../config/materials/clear-glass.toml"),
        "redirecting-film" => include_str!("../../config/materials/redirecting-film.toml"),
        "mirror" => include_str!("../../config/materials/mirror.toml"),
        _ => return None,
    })
}

/// A named preset material: the true BSDF the simulator measures.
pub fn preset(name: &str) -> Result<Material, MaterialError> {
    let text = preset_text(name).ok_or_else(|| MaterialError::UnknownPreset(name.into()))?;
    let label = format!("preset {name}");
    Material::from_text(text, "toml", &label, &mut |p: &str| {
        Err(MaterialError::Io {
            path: p.to_string(),
            detail: "presets do not reference files".into(),
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::geom::Angles;

    fn no_files(p: &str) -> Result<(String, String), MaterialError> {
        Err(MaterialError::Io {
            path: p.to_string(),
            detail: "no such file".into(),
        })
    }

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
        assert!(matches!(
            preset("velvet"),
            Err(MaterialError::UnknownPreset(_))
        ));
    }

    #[test]
    fn material_files_parse_and_bad_ones_name_the_problem() {
        let m = Material::from_text(
            r#"{"type":"sum","parts":[{"weight":1.0,"material":{"type":"lobe","peak_weight":0.3,"width_deg":4,"tilt_deg":0}}]}"#,
            "json",
            "m.json",
            &mut no_files,
        );
        assert!(m.is_ok());
        let bad = Material::from_text(r#"type = "lobe""#, "toml", "bad.toml", &mut no_files)
            .unwrap_err()
            .to_string();
        assert!(
            bad.contains("bad.toml") && bad.contains("peak_weight"),
            "{bad}"
        );
        let e = Material::from_text(
            r#"{"type":"xml","path":"missing.xml"}"#,
            "json",
            "m.json",
            &mut no_files,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("missing.xml"), "{e}");
        let e = Material::from_xml("<WindowElement><Optical>", "broken.xml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("broken.xml"), "{e}");
    }
}
