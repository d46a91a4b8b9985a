//! Noise weighting of the fit: raw detector exports are noisy in a known way (a detector floor
//! plus a relative term, [`crate::fit::noise`]), and in BSDF the floor is divided by
//! |cos θout|, so near-horizon samples carry far more noise than the rest. Weighing each
//! sample's squared residual by 1/σ² as well as by its solid angle lets the quiet samples
//! decide the parameters; negative values stay in the data, with the weight their noise gives.

use crate::bsdf::measured::IncidentSet;
use crate::fit::noise::NoiseModel;
use serde::{Deserialize, Serialize};

/// Whether the fit also weighs samples by the measurement's noise.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum NoiseWeighting {
    /// Solid angle (and the objective's compression) only.
    #[default]
    Off,
    /// Also 1/σ² of each sample's BSDF under the noise model `sqrt(floor² + (relative ·
    /// DSF)²) / |cos θout|`. A term given here (DSF units) is used as given; a term left
    /// `None` is estimated from each set's own scatter. A set whose noise cannot be estimated
    /// keeps its solid-angle weights.
    Model {
        floor: Option<f64>,
        relative: Option<f64>,
    },
}

impl NoiseWeighting {
    /// The noise model of `set`, if this weighting uses one.
    pub fn model_for(&self, set: &IncidentSet) -> Option<NoiseModel> {
        let NoiseWeighting::Model { floor, relative } = *self else {
            return None;
        };
        let estimated = match (floor, relative) {
            (Some(_), Some(_)) => None,
            _ => NoiseModel::estimate(set),
        };
        let m = NoiseModel {
            floor: floor.or(estimated.map(|e| e.floor))?,
            relative: relative.or(estimated.map(|e| e.relative))?,
        };
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        (ok(m.floor) && ok(m.relative) && m.floor + m.relative > 0.0).then_some(m)
    }

    /// Per-sample factors on `set`'s solid-angle weights `w`: 1/σ², normalised so that their
    /// solid-angle mean over the samples with `|cos θout| >= min_cos` is 1 (each set keeps its
    /// total weight; only the balance within it moves). `None` when off or when the set's
    /// noise is unknown.
    pub fn factors(&self, set: &IncidentSet, w: &[f64], min_cos: f64) -> Option<Vec<f64>> {
        let m = self.model_for(set)?;
        // A floor of the floor: a model with no floor would give samples at zero signal an
        // unbounded weight.
        let peak = set
            .samples
            .iter()
            .map(|s| (s.value * s.outgoing.z().abs()).abs())
            .filter(|v| v.is_finite())
            .fold(0.0, f64::max);
        let floor = m.floor.max(1e-3 * peak * m.relative).max(f64::MIN_POSITIVE);
        let m = NoiseModel { floor, ..m };
        let q: Vec<f64> = set
            .samples
            .iter()
            .map(|s| {
                let c = s.outgoing.z().abs();
                let sigma = m.sigma(s.value.max(0.0), c);
                if sigma.is_finite() && sigma > 0.0 {
                    1.0 / (sigma * sigma)
                } else {
                    0.0
                }
            })
            .collect();
        let (mut num, mut den) = (0.0, 0.0);
        for ((s, &wj), &qj) in set.samples.iter().zip(w).zip(&q) {
            if wj.is_finite() && wj >= 0.0 && s.outgoing.z().abs() >= min_cos {
                num += wj * qj;
                den += wj;
            }
        }
        if !(num > 0.0 && den > 0.0 && num.is_finite()) {
            return None;
        }
        let norm = den / num;
        Some(q.into_iter().map(|x| x * norm).collect())
    }
}
