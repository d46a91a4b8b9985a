//! Held-out measurements: how the comparison judges models when no true material is known.
//!
//! Two kinds, both deterministic:
//!
//! * **leave one direction out**: up to [`MAX_LEFT_OUT`] measured incident directions, spread
//!   over the measured range (interior ones first, so the left-out direction is interpolated,
//!   not extrapolated), each left out of a fit in turn and predicted by it;
//! * **random samples**: a seeded [`SAMPLE_FRACTION`] of every set's samples, left out of one
//!   fit and predicted by it.
//!
//! Errors are computed at the held-out samples with their projected solid-angle weights
//! (solid angle × |cos θout|, so the RMS sums weigh samples as the truth grid's equal
//! projected-solid-angle cells do; see [`super::error`]). Samples with an outgoing θ beyond a
//! limit ([`MAX_THETA_OUT_DEG`] by default) are left out of every held-out figure: near the
//! horizon raw detector noise divided by |cos θout| exceeds the real signal many times over
//! (REFERENCE §4: beyond ~80-85° samples are unreliable), and would hide any difference
//! between models. How many were left out is reported with the comparison.

use super::error::{for_each_usable, ErrorKind, IncidentError, Sums};
use crate::bsdf::measured::{IncidentSet, Sample};
use crate::bsdf::{Bsdf, Dir};

/// At most this many directions are left out, one fit each.
pub const MAX_LEFT_OUT: usize = 5;
/// Share of samples held out at random.
pub const SAMPLE_FRACTION: f64 = 0.1;
/// Outgoing θ (degrees from the normal of the detector's side) above which samples are left
/// out of the held-out figures.
pub const MAX_THETA_OUT_DEG: f64 = 85.0;

/// `|cos θout|` below which a sample is beyond `max_theta_out_deg`.
pub fn min_cos(max_theta_out_deg: f64) -> f64 {
    max_theta_out_deg
        .clamp(0.0, 90.0)
        .to_radians()
        .cos()
        .max(0.0)
}

/// Samples of `sets` beyond `max_theta_out_deg`.
pub fn beyond_limit(sets: &[IncidentSet], max_theta_out_deg: f64) -> usize {
    let c = min_cos(max_theta_out_deg);
    sets.iter()
        .flat_map(|s| s.samples.iter())
        .filter(|x| x.outgoing.z().abs() < c)
        .count()
}

/// The distinct incident directions of `sets`, sorted by (theta, phi).
pub fn distinct_directions(sets: &[IncidentSet]) -> Vec<Dir> {
    let mut v: Vec<Dir> = Vec::new();
    for s in sets {
        if !v.iter().any(|d| d.angle_to(s.incident) < 1e-6) {
            v.push(s.incident);
        }
    }
    v.sort_by(|a, b| {
        let (x, y) = (a.angles(), b.angles());
        (x.theta, x.phi)
            .partial_cmp(&(y.theta, y.phi))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    v
}

/// The directions to leave out: interior directions (not the first or last by theta, nor
/// the only one on a side) spread evenly, at most `max`. Fewer than 3 directions give none.
pub fn left_out_directions(sets: &[IncidentSet], max: usize) -> Vec<Dir> {
    let all = distinct_directions(sets);
    if all.len() < 3 || max == 0 {
        return Vec::new();
    }
    let interior: Vec<Dir> = all[1..all.len() - 1].to_vec();
    if interior.len() <= max {
        return interior;
    }
    // Evenly spread indices: the k-th of `max` at the centre of its share.
    (0..max)
        .map(|k| {
            let idx = ((k as f64 + 0.5) * interior.len() as f64 / max as f64).floor() as usize;
            interior[idx.min(interior.len() - 1)]
        })
        .collect()
}

/// The sets without direction `d`.
pub fn without_direction(sets: &[IncidentSet], d: Dir) -> Vec<IncidentSet> {
    sets.iter()
        .filter(|s| s.incident.angle_to(d) >= 1e-6)
        .cloned()
        .collect()
}

/// Counter-based uniform number in [0, 1) (a hash of seed, set and sample index), so the
/// split does not depend on order of evaluation.
fn uniform(seed: u64, a: u64, b: u64) -> f64 {
    use crate::rng::{splitmix64, unit, GOLDEN};
    unit(splitmix64(
        seed ^ a.wrapping_mul(GOLDEN) ^ b.wrapping_mul(0xC2B2_AE3D_27D4_EB4F),
    ))
}

/// Whether sample `j` of set `k` is held out.
pub fn is_held_out(seed: u64, k: usize, j: usize, fraction: f64) -> bool {
    uniform(seed, k as u64, j as u64) < fraction
}

/// Splits every set: `(training sets, held-out index lists)`.
pub fn split_samples(
    sets: &[IncidentSet],
    seed: u64,
    fraction: f64,
) -> (Vec<IncidentSet>, Vec<Vec<usize>>) {
    let mut train = Vec::with_capacity(sets.len());
    let mut held = Vec::with_capacity(sets.len());
    for (k, s) in sets.iter().enumerate() {
        let mut keep: Vec<Sample> = Vec::with_capacity(s.samples.len());
        let mut out = Vec::new();
        for (j, x) in s.samples.iter().enumerate() {
            if is_held_out(seed, k, j, fraction) {
                out.push(j);
            } else {
                keep.push(*x);
            }
        }
        train.push(IncidentSet {
            samples: keep,
            ..s.clone()
        });
        held.push(out);
    }
    (train, held)
}

/// Error of `model` at samples `idx` of `set` (all samples when `idx` is `None`), with
/// solid-angle weights `w`, leaving out samples with `|cos θout| < min_cos` (see [`min_cos`]).
/// The RMS sums weigh each sample by its projected solid angle `w |cos θout|`. The
/// hemispherical difference is scaled from the used samples' share of the set's solid angle
/// (within the limit) to the whole of it.
pub fn sample_error(
    model: &dyn Bsdf,
    set: &IncidentSet,
    w: &[f64],
    idx: Option<&[usize]>,
    kind: ErrorKind,
    min_cos: f64,
) -> Option<IncidentError> {
    let mut s = Sums::default();
    let mut w_used = 0.0;
    let total: f64 = set
        .samples
        .iter()
        .zip(w)
        .filter(|(x, w)| w.is_finite() && x.outgoing.z().abs() >= min_cos)
        .map(|(_, w)| w)
        .sum();
    for_each_usable(set, w, idx, min_cos, |x, wj, c| {
        let fh = model.eval(set.incident, x.outgoing);
        let fh = if fh.is_finite() { fh } else { 0.0 };
        s.add_projected(x.value, fh, wj, c);
        w_used += wj;
    });
    if w_used <= 0.0 {
        return None;
    }
    s.hemi_diff *= total / w_used;
    Some(IncidentError::from_sums(
        set.incident,
        set.component,
        kind,
        s,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::{Angles, Component, Hemisphere, Side};

    fn set(theta: f64) -> IncidentSet {
        IncidentSet {
            incident: Angles::new(theta, 0.0).dir(),
            component: Component::new(Side::Front, Hemisphere::Reflection),
            samples: (0..1000)
                .map(|k| Sample {
                    outgoing: Angles::new((k % 80) as f64, (k * 7 % 360) as f64).dir(),
                    value: 0.1,
                })
                .collect(),
            label: None,
        }
    }

    #[test]
    fn left_out_directions_are_interior_and_spread() {
        let sets: Vec<_> = (0..9).map(|k| set(k as f64 * 10.0)).collect();
        let d = left_out_directions(&sets, 5);
        assert_eq!(d.len(), 5);
        let th: Vec<f64> = d.iter().map(|x| x.angles().theta.round()).collect();
        assert!(th.iter().all(|&t| t > 0.0 && t < 80.0), "{th:?}");
        assert!(th.windows(2).all(|w| w[1] > w[0]), "{th:?}");
        assert!(left_out_directions(&sets[..2], 5).is_empty());
    }

    #[test]
    fn split_is_seeded_and_near_the_fraction() {
        let sets = vec![set(10.0), set(20.0)];
        let (train, held) = split_samples(&sets, 7, 0.1);
        let n: usize = held.iter().map(Vec::len).sum();
        assert!((150..250).contains(&n), "{n}");
        assert_eq!(train[0].samples.len() + held[0].len(), 1000);
        assert_eq!(split_samples(&sets, 7, 0.1).1, held);
        assert_ne!(split_samples(&sets, 8, 0.1).1, held);
    }
}
