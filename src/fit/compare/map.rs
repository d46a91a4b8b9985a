//! The data behind the hemisphere map chart: measured values, a model's values and their
//! residual for one incident set, binned on the projected-solid-angle disk.
//!
//! The disk is the outgoing hemisphere projected along the normal, `(x, y) = (o.x, o.y)`, so
//! `r = sin θo` and equal areas on the disk are equal projected solid angles. Binning keeps the
//! chart small (a pgII set holds ~100,000 samples); each cell shows the mean of its samples.

use crate::bsdf::measured::IncidentSet;
use crate::bsdf::{Angles, Bsdf};
use serde::{Deserialize, Serialize};

/// Binned values on an `n x n` grid over `[-1, 1]^2`; `None` where no sample falls.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HemiMap {
    pub incident: Angles,
    pub component: String,
    pub model_label: String,
    pub n: usize,
    /// Row-major, row 0 at y = -1.
    pub measured: Vec<Option<f64>>,
    pub model: Vec<Option<f64>>,
}

impl HemiMap {
    /// `model - measured` per cell.
    pub fn residual(&self) -> Vec<Option<f64>> {
        self.measured
            .iter()
            .zip(&self.model)
            .map(|(a, b)| match (a, b) {
                (Some(a), Some(b)) => Some(b - a),
                _ => None,
            })
            .collect()
    }
}

/// Bins `set` and `model` at the set's sample directions on an `n x n` grid.
pub fn hemisphere_map(set: &IncidentSet, model: &dyn Bsdf, label: &str, n: usize) -> HemiMap {
    let n = n.max(2);
    let mut sm = vec![0.0; n * n];
    let mut sf = vec![0.0; n * n];
    let mut cnt = vec![0usize; n * n];
    for s in &set.samples {
        let o = s.outgoing;
        let ix = (((o.x() + 1.0) * 0.5 * n as f64) as usize).min(n - 1);
        let iy = (((o.y() + 1.0) * 0.5 * n as f64) as usize).min(n - 1);
        let k = iy * n + ix;
        sm[k] += s.value;
        sf[k] += model.eval(set.incident, o);
        cnt[k] += 1;
    }
    let avg = |v: &[f64]| -> Vec<Option<f64>> {
        v.iter()
            .zip(&cnt)
            .map(|(&x, &c)| (c > 0).then(|| x / c as f64))
            .collect()
    };
    HemiMap {
        incident: set.incident.angles(),
        component: set.component.name(),
        model_label: label.to_string(),
        n,
        measured: avg(&sm),
        model: avg(&sf),
    }
}

/// The set a hemisphere map shows: the one nearest `want`, else nearest the median measured
/// direction (by theta, then phi); among sets at that direction, the one with most samples.
pub fn pick_set(sets: &[IncidentSet], want: Option<Angles>) -> Option<&IncidentSet> {
    let target = match want {
        Some(a) => a.dir(),
        None => {
            let dirs = super::heldout::distinct_directions(sets);
            *dirs.get(dirs.len() / 2)?
        }
    };
    sets.iter()
        .filter(|s| !s.samples.is_empty())
        .min_by(|a, b| {
            let (da, db) = (a.incident.angle_to(target), b.incident.angle_to(target));
            (da * 1e3)
                .round()
                .total_cmp(&(db * 1e3).round())
                .then(b.samples.len().cmp(&a.samples.len()))
        })
}

/// The hemisphere map of a comparison's most accurate candidate (lowest headline rel_rms).
pub fn best_map(
    sets: &[IncidentSet],
    outcome: &super::CompareOutcome,
    want: Option<Angles>,
    n: usize,
) -> Option<HemiMap> {
    let c = &outcome.comparison;
    let k = c
        .candidates
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.error.rel_rms.total_cmp(&b.1.error.rel_rms))?
        .0;
    let set = pick_set(sets, want)?;
    Some(hemisphere_map(
        set,
        outcome.models.get(k)?.as_ref(),
        &c.candidates[k].label,
        n,
    ))
}
