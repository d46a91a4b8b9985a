//! What a Walter fit reports: the `fit` object of PARAMS.json (samples, restarts, objective,
//! convergence, warnings, per-incident errors), the file itself, and per-side details.

use super::component::ComponentFit;
use super::warnings::FitWarning;
use super::Prepared;
use crate::bsdf::walter::{WalterModel, WalterParams};
use crate::bsdf::Side;
use serde::{Deserialize, Serialize};

/// Fit quality of one incident direction (both hemispheres).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PerIncident {
    pub theta: f64,
    pub phi: f64,
    /// `sqrt(Σ w (f_model − f_meas)² / Σ w f_meas²)` over this direction's samples.
    pub rel_rms: f64,
}

/// The `fit` object of PARAMS.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    /// Samples used (after exclusions).
    pub samples: usize,
    pub restarts: usize,
    pub seconds: f64,
    /// The final objective `E` (see the module docs) over all sides and hemispheres.
    pub objective: f64,
    pub metric: String,
    pub converged: bool,
    pub warnings: Vec<FitWarning>,
    pub per_incident: Vec<PerIncident>,
}

/// Per-side details for tests and benchmarks (not part of PARAMS.json).
#[derive(Clone, Debug, PartialEq)]
pub struct SideDetail {
    pub side: Side,
    pub reflection: ComponentFit,
    pub transmission: ComponentFit,
    pub outliers: usize,
}

/// PARAMS.json as written (and read back by `formats::model`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParamsFile {
    pub model: String,
    pub front: Option<WalterParams>,
    pub back: Option<WalterParams>,
    pub fit: FitReport,
    /// `relative units` when the fitted data were raw detector values kept uncalibrated on
    /// purpose; absent for BSDF in 1/sr.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub units: Option<String>,
    /// `true` when the fit weighed samples by the detector's noise model too (raw exports;
    /// see `FitOptions::noise`); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_weighted: Option<bool>,
}

impl Prepared {
    /// Relative RMS error of `model` per incident direction.
    pub(super) fn per_incident(&self, model: &WalterModel) -> Vec<PerIncident> {
        let mut num = vec![0.0; self.groups.len()];
        let mut den = vec![0.0; self.groups.len()];
        for (sd, p) in self.sides.iter().zip([model.front, model.back]) {
            let Some(p) = p else { continue };
            let a2r = p.alpha_r * p.alpha_r;
            let a2t = p.alpha_t * p.alpha_t;
            let eta = p.eta_o / p.eta_i;
            let c = [p.kd, p.ksr * p.f0r, p.ksr * (1.0 - p.f0r)];
            let k = p.kst * (1.0 - p.f0t);
            for &(g, a, b) in &sd.refl_ranges {
                for q in &sd.refl[a..b] {
                    let x = q.row(a2r);
                    let m = c[0] * x[0] + c[1] * x[1] + c[2] * x[2];
                    num[g] += q.wsa * (m - q.y) * (m - q.y);
                    den[g] += q.wsa * q.y * q.y;
                }
            }
            for &(g, a, b) in &sd.trans_ranges {
                for q in &sd.trans[a..b] {
                    let m = k * q.lobe(a2t, eta);
                    num[g] += q.wsa * (m - q.y) * (m - q.y);
                    den[g] += q.wsa * q.y * q.y;
                }
            }
        }
        self.groups
            .iter()
            .enumerate()
            .map(|(g, gr)| {
                let a = gr.incident.angles();
                PerIncident {
                    theta: a.theta,
                    phi: a.phi,
                    rel_rms: if den[g] > 0.0 {
                        (num[g] / den[g]).sqrt()
                    } else {
                        0.0
                    },
                }
            })
            .collect()
    }
}
