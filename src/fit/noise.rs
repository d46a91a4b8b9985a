//! The measurement's own noise, estimated from the data: what the Walter fit weighs samples by
//! when it fits raw exports ([`crate::fit::walter::NoiseWeighting`]), and how far a perfect
//! model would still be from the samples, so a comparison's held-out figure can be read
//! against it ([`crate::fit::compare::noise`]).
//!
//! The model is the detector's: in DSF (the detector's signal, BSDF · |cos θout|) a sample's
//! standard deviation is `sqrt(floor² + (relative · DSF)²)`: a constant floor (dark noise,
//! which is also why near-horizon and off-peak samples go negative) plus a term proportional to
//! the signal (lamp flicker, range switching). In BSDF the same noise is divided by |cos θout|,
//! which is why raw noise near the horizon can exceed the real peak many times over.
//!
//! Both terms come from the local scatter of neighbouring samples: the pgII records samples
//! along detector paths, so consecutive samples of a set are neighbours on the sphere. For
//! every run of four consecutive samples each within [`NEIGHBOUR_DEG`] of the next, the third
//! difference `d = x0 − 3x1 + 3x2 − x3` of their DSF is blind to any locally quadratic signal
//! and has deviation `√20 σ` for white noise; it is also uncorrelated with the run's mean, so
//! sorting runs by their mean level does not select on the noise. The runs are split into
//! bands of level; each band's variance (the mean of d²/20 within ten robust deviations) is
//! fitted by
//! `floor² + relative² · level²` with relative residuals.
//!
//! Negative values are kept as measured: they are what the noise model describes.

use crate::bsdf::measured::IncidentSet;
use serde::{Deserialize, Serialize};

/// Two samples farther apart than this (degrees) are not neighbours.
pub const NEIGHBOUR_DEG: f64 = 1.0;
/// Fewer usable runs of four than this give no estimate; also the least per level band.
const MIN_RUNS: usize = 30;
/// Standard deviation of the third difference `x0 − 3x1 + 3x2 − x3` of white noise of unit
/// deviation: √(1 + 9 + 9 + 1).
const DIFF_GAIN: f64 = 4.472_135_954_999_58;

/// A detector noise model in DSF units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseModel {
    /// Standard deviation at zero signal, DSF units.
    pub floor: f64,
    /// Standard deviation per unit DSF.
    pub relative: f64,
}

impl NoiseModel {
    /// Estimates the model from the local scatter of `set`'s consecutive samples.
    pub fn estimate(set: &IncidentSet) -> Option<NoiseModel> {
        let s = &set.samples;
        if s.len() < 4 {
            return None;
        }
        let near = NEIGHBOUR_DEG.to_radians().cos();
        let close = |a: usize| s[a].outgoing.vec().dot(s[a + 1].outgoing.vec()) >= near;
        let dsf = |k: usize| s[k].value * s[k].outgoing.z().abs();
        // (signal level, third difference) of every run of four neighbouring samples.
        let mut runs: Vec<(f64, f64)> = Vec::new();
        for k in 0..s.len() - 3 {
            if !(close(k) && close(k + 1) && close(k + 2)) {
                continue;
            }
            let v = [dsf(k), dsf(k + 1), dsf(k + 2), dsf(k + 3)];
            let d = v[0] - 3.0 * v[1] + 3.0 * v[2] - v[3];
            let level = 0.25 * (v[0] + v[1] + v[2] + v[3]);
            if d.is_finite() && level.is_finite() {
                runs.push((level, d));
            }
        }
        if runs.len() < MIN_RUNS {
            return None;
        }
        // Variance per band of signal level (the mean of d² within ten robust deviations, so
        // a spike does not count but a band's spread of noise levels does), then
        // var = floor² + relative² level².
        runs.sort_by(|x, y| x.0.total_cmp(&y.0));
        let bands = (runs.len() / MIN_RUNS).clamp(1, 50);
        let mut pts: Vec<(f64, f64)> = Vec::with_capacity(bands); // (level², variance)
        for b in 0..bands {
            let band = &runs[b * runs.len() / bands..(b + 1) * runs.len() / bands];
            let mut ad: Vec<f64> = band.iter().map(|r| r.1.abs()).collect();
            let clip = 10.0 * 1.4826 * median(&mut ad);
            let kept: Vec<f64> = band
                .iter()
                .map(|r| r.1)
                .filter(|d| d.abs() <= clip)
                .collect();
            if kept.is_empty() {
                continue;
            }
            let var = kept.iter().map(|d| d * d).sum::<f64>()
                / kept.len() as f64
                / (DIFF_GAIN * DIFF_GAIN);
            let l2 = band.iter().map(|r| r.0 * r.0).sum::<f64>() / band.len() as f64;
            pts.push((l2, var));
        }
        let (a2, b2) = fit_variance(&pts);
        Some(NoiseModel {
            floor: a2.sqrt(),
            relative: b2.sqrt(),
        })
    }

    /// The standard deviation of a BSDF sample of value `f` at outgoing `|cos θout|`.
    pub fn sigma(&self, f: f64, cos_o: f64) -> f64 {
        let c = cos_o.max(1e-6);
        let dsf = f * c;
        (self.floor * self.floor + (self.relative * dsf).powi(2)).sqrt() / c
    }
}

/// Non-negative `(a², b²)` minimising Σ ((a² + b² x − v) / v)² over the bands `(x, v)`:
/// relative residuals, so the weak bands (the floor) count as much as the strong ones.
fn fit_variance(pts: &[(f64, f64)]) -> (f64, f64) {
    let w = |v: f64| if v > 0.0 { 1.0 / (v * v) } else { 0.0 };
    let (mut s00, mut s01, mut s11, mut t0, mut t1) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &(x, v) in pts {
        let k = w(v);
        s00 += k;
        s01 += k * x;
        s11 += k * x * x;
        t0 += k * v;
        t1 += k * x * v;
    }
    let det = s00 * s11 - s01 * s01;
    if det.abs() > 1e-300 {
        let a = (t0 * s11 - t1 * s01) / det;
        let b = (s00 * t1 - s01 * t0) / det;
        if a >= 0.0 && b >= 0.0 {
            return (a, b);
        }
    }
    // One term only: the better of floor alone and relative alone.
    let a_only = if s00 > 0.0 { (t0 / s00).max(0.0) } else { 0.0 };
    let b_only = if s11 > 0.0 { (t1 / s11).max(0.0) } else { 0.0 };
    let cost = |a: f64, b: f64| {
        pts.iter()
            .map(|&(x, v)| w(v) * (a + b * x - v).powi(2))
            .sum::<f64>()
    };
    if cost(a_only, 0.0) <= cost(0.0, b_only) {
        (a_only, 0.0)
    } else {
        (0.0, b_only)
    }
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::measured::Sample;
    use crate::bsdf::{Angles, Component, Hemisphere, Side};

    /// SplitMix64 normal.
    fn normal(seed: u64, k: u64) -> f64 {
        let u = crate::fit::walter::synth::uniform(seed, k, 0).max(1e-300);
        let v = crate::fit::walter::synth::uniform(seed, k, 1);
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }

    #[test]
    fn recovers_floor_and_relative_term_from_path_order() {
        let (floor, rel) = (0.002, 0.03);
        let mut samples = Vec::new();
        let mut k = 0u64;
        for it in 0..28 {
            let th = 1.5 + 3.0 * it as f64;
            let n = (360.0 * th.to_radians().sin() / 0.2) as usize;
            for ip in 0..n {
                let o = Angles::new(th, 360.0 * ip as f64 / n as f64).dir();
                // A smooth signal: a strong lobe near the normal, weak elsewhere.
                let dsf = 0.5 * (-(th / 12.0).powi(2)).exp() + 0.001 * o.z();
                let sd = (floor * floor + (rel * dsf).powi(2)).sqrt();
                let v = dsf + sd * normal(3, k);
                k += 1;
                samples.push(Sample {
                    outgoing: o,
                    value: v / o.z(),
                });
            }
        }
        let set = IncidentSet {
            incident: Angles::new(0.0, 0.0).dir(),
            component: Component::new(Side::Front, Hemisphere::Reflection),
            samples,
            label: None,
        };
        let m = NoiseModel::estimate(&set).unwrap();
        assert!((m.floor / floor - 1.0).abs() < 0.1, "{m:?}");
        assert!((m.relative / rel - 1.0).abs() < 0.25, "{m:?}");
    }
}
