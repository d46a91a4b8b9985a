//! The measurement's own noise level in the held-out metrics: what a perfect model would score
//! under the detector noise model estimated from the data ([`crate::fit::noise`]), shown next
//! to each held-out figure so a reader sees which candidates are already at the noise.

use super::error::{for_each_usable, Sums};
use crate::bsdf::measured::IncidentSet;
use crate::fit::metrics::LOG_EPS;
pub use crate::fit::noise::{NoiseModel, NEIGHBOUR_DEG};

/// What a perfect model would score under noise model `m` at the samples `idx` of `set` (all
/// when `None`) with solid-angle weights `w`, leaving out samples with `|cos θout| <
/// min_cos`: the sums of [`super::error`] with the noise standing in for the model's error.
/// The RMS sums use σ², the log sum the log ratio of f ± σ, the hemispherical sum the
/// standard deviation of the weighted sum.
pub fn sums(
    m: &NoiseModel,
    set: &IncidentSet,
    w: &[f64],
    idx: Option<&[usize]>,
    min_cos: f64,
) -> Sums {
    let mut s = Sums::default();
    let mut hemi_var = 0.0;
    for_each_usable(set, w, idx, min_cos, |x, wj, c| {
        let wp = wj * c;
        let sigma = m.sigma(x.value, c);
        let f = x.value;
        s.sq_err += wp * sigma * sigma;
        s.sq_ref += wp * f * f;
        // E[log10²((f + ε)/(f + σz + ε))] over z ~ N(0, 1), by 3-point Gauss-Hermite
        // (z = 0, ±√3 with weights 2/3, 1/6, 1/6), with the measured value clamped at 0
        // as the held-out log metric does.
        let base = f.max(0.0) + LOG_EPS;
        let at = |z: f64| {
            ((base) / ((f + z * sigma).max(0.0) + LOG_EPS))
                .log10()
                .powi(2)
        };
        let r3 = 3f64.sqrt();
        s.sq_log += wp * (at(r3) + at(-r3)) / 6.0;
        s.weight += wp;
        hemi_var += (wj * c * sigma).powi(2);
    });
    s.hemi_diff = hemi_var.sqrt();
    s
}
