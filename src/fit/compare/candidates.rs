//! The candidate set: which representations a comparison builds, and building each one's
//! file from a fitted model.
//!
//! * Walter: its parameter JSON (`walter-params`) and its TensorTree3 (`walter-tt3-gN`);
//! * Ward route: TensorTree3 `-g 4..7` (`ward-tt3-gN`), TensorTree4 `-g 4..6`
//!   (`ward-tt4-gN`), Klems Full and Half (`klems-full`, `klems-half`).
//!
//! Every Ward candidate is sampled from one Ward fit; every Walter candidate from one Walter
//! fit. Each tree build is itself parallel (the builder evaluates its boxes on all cores), so
//! candidates are built one after another, which also keeps each one's peak memory its own.

use super::quantize::Cells;
use crate::bsdf::klems::KlemsBasis;
use crate::bsdf::ttree::Prune;
use crate::bsdf::Bsdf;
use crate::fit::export::{self, TreeSpec};
use crate::fit::walter::WalterFit;
use crate::fit::ward::{output, WardModel};
use crate::formats::xml::{self, Metadata, XmlBsdf};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Which Klems basis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KlemsKind {
    Full,
    Half,
}

/// One candidate representation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum CandidateSpec {
    WalterParams,
    WalterTree3(u32),
    WardTree3(u32),
    WardTree4(u32),
    Klems(KlemsKind),
}

/// Which fit a candidate comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    Walter,
    Ward,
}

impl CandidateSpec {
    /// The full list.
    pub fn all() -> Vec<CandidateSpec> {
        let mut v = vec![CandidateSpec::WalterParams, CandidateSpec::WalterTree3(6)];
        v.extend((4..=7).map(CandidateSpec::WardTree3));
        v.extend((4..=6).map(CandidateSpec::WardTree4));
        v.push(CandidateSpec::Klems(KlemsKind::Full));
        v.push(CandidateSpec::Klems(KlemsKind::Half));
        v
    }

    /// A small list for tests and quick looks: every kind once, at low resolution.
    pub fn quick() -> Vec<CandidateSpec> {
        vec![
            CandidateSpec::WalterParams,
            CandidateSpec::WalterTree3(4),
            CandidateSpec::WardTree3(4),
            CandidateSpec::WardTree3(5),
            CandidateSpec::WardTree4(4),
            CandidateSpec::Klems(KlemsKind::Half),
        ]
    }

    /// Parses a comma-separated list of labels, or `all` / `quick`.
    pub fn parse_list(s: &str) -> Result<Vec<CandidateSpec>, String> {
        match s.trim() {
            "all" => return Ok(Self::all()),
            "quick" => return Ok(Self::quick()),
            _ => {}
        }
        let mut v: Vec<CandidateSpec> = Vec::new();
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let c: CandidateSpec = part.parse()?;
            if !v.contains(&c) {
                v.push(c);
            }
        }
        if v.is_empty() {
            return Err("no candidate named".into());
        }
        Ok(v)
    }

    pub fn method(self) -> Method {
        match self {
            CandidateSpec::WalterParams | CandidateSpec::WalterTree3(_) => Method::Walter,
            _ => Method::Ward,
        }
    }

    /// `params-json`, `TensorTree3`, `TensorTree4`, `Klems Full`, `Klems Half`.
    pub fn format(self) -> &'static str {
        match self {
            CandidateSpec::WalterParams => "params-json",
            CandidateSpec::WalterTree3(_) | CandidateSpec::WardTree3(_) => "TensorTree3",
            CandidateSpec::WardTree4(_) => "TensorTree4",
            CandidateSpec::Klems(KlemsKind::Full) => "Klems Full",
            CandidateSpec::Klems(KlemsKind::Half) => "Klems Half",
        }
    }

    /// `bsdf2ttree -g` resolution, for trees.
    pub fn resolution(self) -> Option<u32> {
        match self {
            CandidateSpec::WalterTree3(g)
            | CandidateSpec::WardTree3(g)
            | CandidateSpec::WardTree4(g) => Some(g),
            _ => None,
        }
    }

    /// The file name under `models/`.
    pub fn file_name(self) -> String {
        match self {
            CandidateSpec::WalterParams => "walter-params.json".into(),
            other => format!("{other}.xml"),
        }
    }

    /// The cell structure, for held-out errors.
    pub fn cells(self) -> Cells {
        match self {
            CandidateSpec::WalterParams => Cells::Exact,
            CandidateSpec::WalterTree3(g) | CandidateSpec::WardTree3(g) => Cells::Tree3(g),
            CandidateSpec::WardTree4(g) => Cells::Tree4(g),
            CandidateSpec::Klems(KlemsKind::Full) => Cells::Klems(KlemsBasis::full()),
            CandidateSpec::Klems(KlemsKind::Half) => Cells::Klems(KlemsBasis::half()),
        }
    }
}

impl fmt::Display for CandidateSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CandidateSpec::WalterParams => write!(f, "walter-params"),
            CandidateSpec::WalterTree3(g) => write!(f, "walter-tt3-g{g}"),
            CandidateSpec::WardTree3(g) => write!(f, "ward-tt3-g{g}"),
            CandidateSpec::WardTree4(g) => write!(f, "ward-tt4-g{g}"),
            CandidateSpec::Klems(KlemsKind::Full) => write!(f, "klems-full"),
            CandidateSpec::Klems(KlemsKind::Half) => write!(f, "klems-half"),
        }
    }
}

impl FromStr for CandidateSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || {
            format!(
                "unknown candidate `{s}` (expected walter-params, walter-tt3-gN (N 3..=7), \
                 ward-tt3-gN (3..=8), ward-tt4-gN (3..=6), klems-full, klems-half, all or quick)"
            )
        };
        let res = |p: &str, lo: u32, hi: u32| -> Result<u32, String> {
            p.parse::<u32>()
                .ok()
                .filter(|g| (lo..=hi).contains(g))
                .ok_or_else(bad)
        };
        Ok(match s.trim() {
            "walter-params" => CandidateSpec::WalterParams,
            "klems-full" => CandidateSpec::Klems(KlemsKind::Full),
            "klems-half" => CandidateSpec::Klems(KlemsKind::Half),
            t => {
                if let Some(g) = t.strip_prefix("walter-tt3-g") {
                    CandidateSpec::WalterTree3(res(g, 3, 7)?)
                } else if let Some(g) = t.strip_prefix("ward-tt3-g") {
                    CandidateSpec::WardTree3(res(g, 3, 8)?)
                } else if let Some(g) = t.strip_prefix("ward-tt4-g") {
                    CandidateSpec::WardTree4(res(g, 3, 6)?)
                } else {
                    return Err(bad());
                }
            }
        })
    }
}

/// A built candidate file.
pub struct Built {
    /// The file's text (JSON or LBNL XML).
    pub text: String,
    /// The model as stored, read back from `text` (so errors are of what the file holds).
    pub bsdf: Box<dyn Bsdf>,
}

/// Builds a candidate from the fits. `walter` / `ward` are `None` when that route failed.
/// `units` (`1/sr` or `relative units`) is what the fitted values are in: relative units are
/// recorded in the Walter parameter file (the XML files say so through `meta`).
pub fn build(
    spec: CandidateSpec,
    walter: Option<&WalterFit>,
    ward: Option<&WardModel>,
    meta: &Metadata,
    units: &str,
    klems_strata: usize,
) -> Result<Built, String> {
    let need_walter = || walter.ok_or_else(|| "the Walter fit failed".to_string());
    let need_ward = || ward.ok_or_else(|| "the Ward route failed".to_string());
    let from_xml = |doc: XmlBsdf| -> Result<Built, String> {
        let text = xml::to_string(&doc);
        let back = xml::read(&text, &spec.file_name()).map_err(|e| e.to_string())?;
        Ok(Built {
            text,
            bsdf: Box::new(back),
        })
    };
    match spec {
        CandidateSpec::WalterParams => {
            let fit = need_walter()?;
            let mut params = fit.params_file();
            if units == crate::formats::pabopto::calibration::RELATIVE_UNITS {
                params.units = Some(units.to_string());
            }
            let text = serde_json::to_string_pretty(&params).map_err(|e| e.to_string())? + "\n";
            Ok(Built {
                text,
                bsdf: Box::new(fit.model()),
            })
        }
        CandidateSpec::WalterTree3(g) => {
            let fit = need_walter()?;
            let model: &dyn Bsdf = &fit.model();
            let doc = export::tensor_tree_xml(model, &TreeSpec::radiance(3, g), meta)
                .map_err(|e| e.to_string())?;
            from_xml(doc)
        }
        CandidateSpec::WardTree3(g) | CandidateSpec::WardTree4(g) => {
            let m = need_ward()?;
            let rank = if matches!(spec, CandidateSpec::WardTree3(_)) {
                3
            } else {
                4
            };
            let spec = TreeSpec::cells(rank, g, Prune::Percentile(90.0));
            let doc = export::tensor_tree_xml(m, &spec, meta).map_err(|e| e.to_string())?;
            from_xml(doc)
        }
        CandidateSpec::Klems(kind) => {
            let m = need_ward()?;
            let basis = match kind {
                KlemsKind::Full => KlemsBasis::full(),
                KlemsKind::Half => KlemsBasis::half(),
            };
            let doc = output::klems_xml_on(m, &basis, klems_strata, klems_strata, meta)
                .map_err(|e| e.to_string())?;
            from_xml(doc)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_round_trip() {
        for c in CandidateSpec::all() {
            assert_eq!(c.to_string().parse::<CandidateSpec>(), Ok(c));
        }
        assert_eq!(CandidateSpec::all().len(), 11);
        assert!("ward-tt4-g9".parse::<CandidateSpec>().is_err());
        assert!(CandidateSpec::parse_list("walter-params, klems-half")
            .unwrap()
            .contains(&CandidateSpec::Klems(KlemsKind::Half)));
        assert!(CandidateSpec::parse_list("nope").is_err());
    }
}
