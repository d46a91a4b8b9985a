//! Loading any model goniod understands from its text, behind the one [`Bsdf`] interface.
//!
//! * LBNL XML (Klems or tensor tree), recognised by a leading `<`;
//! * Walter parameters as JSON: either the bare object of the nine parameters (evaluated for
//!   any vectors, exactly like `rcalc -f WalterBSDF.cal`) or the `PARAMS.json` the Walter fit
//!   writes, `{"model": "walter", "front": {...} | null, "back": {...} | null, ...}`, where
//!   "front" answers a source on +Z.

use crate::bsdf::walter::{WalterModel, WalterParams};
use crate::bsdf::{Bsdf, Component, Dir, Hemisphere};
use serde::Deserialize;
use thiserror::Error;

/// Why a model could not be loaded.
#[derive(Debug, Error)]
pub enum ModelError {
    #[error("{name}: empty model file")]
    Empty { name: String },
    #[error("{name}: not a goniod model (expected LBNL XML or Walter JSON)")]
    Unknown { name: String },
    #[error("{name}: {message}")]
    Json { name: String, message: String },
    #[error("{name}: field `{field}`: {message}")]
    Field {
        name: String,
        field: String,
        message: String,
    },
    #[error("{0}")]
    Xml(String),
}

/// A loaded model of any representation.
pub enum Model {
    Walter(WalterModel),
    Xml(Box<super::xml::XmlBsdf>),
}

impl Model {
    /// The model as the common interface.
    pub fn as_bsdf(&self) -> &dyn Bsdf {
        match self {
            Model::Walter(w) => w,
            Model::Xml(x) => x.as_ref(),
        }
    }
}

impl Bsdf for Model {
    fn eval(&self, incident: Dir, outgoing: Dir) -> f64 {
        self.as_bsdf().eval(incident, outgoing)
    }
    fn components(&self) -> Vec<Component> {
        self.as_bsdf().components()
    }
    fn describe(&self) -> String {
        self.as_bsdf().describe()
    }
    fn hemispherical(&self, incident: Dir, kind: Hemisphere) -> f64 {
        self.as_bsdf().hemispherical(incident, kind)
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ParamsFile {
    model: String,
    front: Option<WalterParams>,
    back: Option<WalterParams>,
    #[serde(default)]
    #[allow(dead_code)]
    fit: Option<serde_json::Value>,
    #[serde(default)]
    #[allow(dead_code)]
    units: Option<String>,
    #[serde(default)]
    #[allow(dead_code)]
    noise_weighted: Option<bool>,
}

/// What a model file's values are in: [`RELATIVE_UNITS`](crate::formats::pabopto::calibration::RELATIVE_UNITS)
/// when its PARAMS.json says `"units": "relative units"` or its XML `<Material>` carries the
/// relative-values note, else `1/sr`.
pub fn units_of(model: &Model, text: &str) -> &'static str {
    use crate::formats::pabopto::calibration::{ABSOLUTE_UNITS, RELATIVE_UNITS};
    let relative = match model {
        Model::Walter(_) => serde_json::from_str::<serde_json::Value>(text)
            .ok()
            .and_then(|v| v.get("units").and_then(|u| u.as_str()).map(str::to_owned))
            .is_some_and(|u| u == RELATIVE_UNITS),
        Model::Xml(x) => x
            .material_field("Comments")
            .is_some_and(|c| c.starts_with("values in relative units")),
    };
    if relative {
        RELATIVE_UNITS
    } else {
        ABSOLUTE_UNITS
    }
}

/// Parses Walter JSON: the bare nine-parameter object or a `PARAMS.json`.
pub fn parse_walter_json(text: &str, name: &str) -> Result<WalterModel, ModelError> {
    let value: serde_json::Value = serde_json::from_str(text).map_err(|e| ModelError::Json {
        name: name.to_string(),
        message: format!(
            "invalid JSON at line {}, column {}: {e}",
            e.line(),
            e.column()
        ),
    })?;
    let json_err = |e: serde_json::Error| ModelError::Json {
        name: name.to_string(),
        message: e.to_string(),
    };
    let model = if value.get("model").is_some() {
        let f: ParamsFile = serde_json::from_value(value).map_err(json_err)?;
        if f.model != "walter" {
            return Err(ModelError::Field {
                name: name.to_string(),
                field: "model".into(),
                message: format!("expected \"walter\", got {:?}", f.model),
            });
        }
        if f.front.is_none() && f.back.is_none() {
            return Err(ModelError::Field {
                name: name.to_string(),
                field: "front".into(),
                message: "both \"front\" and \"back\" are null".into(),
            });
        }
        WalterModel {
            front: f.front,
            back: f.back,
        }
    } else {
        let p: WalterParams = serde_json::from_value(value).map_err(json_err)?;
        WalterModel::both_sides(p)
    };
    for (side, p) in [("front", &model.front), ("back", &model.back)] {
        if let Some(p) = p {
            p.validate().map_err(|m| ModelError::Field {
                name: name.to_string(),
                field: format!("{side}.{}", m.split(':').next().unwrap_or("")),
                message: m.split_once(": ").map(|x| x.1).unwrap_or(&m).to_string(),
            })?;
        }
    }
    Ok(model)
}

/// Parses any model from its text; `name` (usually the file name) appears in errors.
pub fn parse_model(text: &str, name: &str) -> Result<Model, ModelError> {
    let t = text.trim_start_matches('\u{feff}').trim_start();
    match t.chars().next() {
        None => Err(ModelError::Empty {
            name: name.to_string(),
        }),
        Some('{') => Ok(Model::Walter(parse_walter_json(t, name)?)),
        Some('<') => parse_xml_model(text, name),
        Some(_) => Err(ModelError::Unknown {
            name: name.to_string(),
        }),
    }
}

fn parse_xml_model(text: &str, name: &str) -> Result<Model, ModelError> {
    let x = super::xml::read(text, name).map_err(|e| ModelError::Xml(e.to_string()))?;
    Ok(Model::Xml(Box::new(x)))
}

#[cfg(test)]
mod tests {
    use super::*;

    const BARE: &str = r#"{"kd":0.1,"ksr":1,"f0r":0.04,"alpha_r":0.1,"kst":0.5,"eta_i":1,"eta_o":1.5,"f0t":0.04,"alpha_t":0.2}"#;

    #[test]
    fn bare_parameters_answer_both_sides() {
        let Model::Walter(m) = parse_model(BARE, "x.json").unwrap() else {
            panic!("not walter")
        };
        assert!(m.front.is_some() && m.back.is_some());
    }

    #[test]
    fn params_file_with_one_side() {
        let text =
            format!(r#"{{"model":"walter","front":{BARE},"back":null,"fit":{{"samples":3}}}}"#);
        let Model::Walter(m) = parse_model(&text, "p.json").unwrap() else {
            panic!("not walter")
        };
        assert!(m.front.is_some() && m.back.is_none());
    }

    #[test]
    fn errors_name_the_field() {
        let bad = BARE.replace("\"alpha_r\":0.1", "\"alpha_r\":-1");
        let e = parse_model(&bad, "bad.json").err().unwrap().to_string();
        assert!(e.contains("bad.json") && e.contains("alpha_r"), "{e}");
        let e = parse_model(r#"{"kd": 1}"#, "few.json")
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("few.json") && e.contains("missing field"), "{e}");
        let e = parse_model("{\"kd\": ", "trunc.json")
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("line 1"), "{e}");
        assert!(parse_model("", "e").is_err());
        assert!(parse_model("hello", "h").is_err());
    }
}
