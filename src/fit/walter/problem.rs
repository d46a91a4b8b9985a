//! The fit's data, prepared once: per-sample geometry that does not depend on the nonlinear
//! parameters, the combined weight, and the streaming objectives.
//!
//! Reflection and transmission are separate problems (they share no parameter, REFERENCE §4):
//!
//! * reflection, for roughness `alpha_r`: `f = kd/π + a·L + b·L·(1−i·h)⁵` with
//!   `L = D G1 G1 / (4 iz oz)`, linear in `(kd, a, b) = (kd, ksr·f0r, ksr·(1−f0r))`; everything
//!   but `D` and `G1` is fixed by the geometry and precomputed;
//! * transmission, for `(alpha_t, eta)` with `eta = eta_o/eta_i`: `f = K·T` with
//!   `K = kst·(1−f0t)`; the half vector moves with `eta`, so only the unit vectors and the `G1`
//!   tangents are precomputed.
//!
//! Each evaluation streams the points in parallel chunks into the ≤3×3 normal equations and
//! solves them by exact NNLS ([`super::nnls`]): no buffer proportional to the sample count is
//! allocated per evaluation. The chunk partial sums are collected (one small entry per 8192
//! samples) and added in chunk order, so the result does not depend on thread scheduling and a
//! fit is bit-for-bit reproducible for a given seed.

use super::nnls::Normal;
use glam::DVec3;
use rayon::prelude::*;
use std::f64::consts::{FRAC_1_PI, PI};

/// Points per parallel work item: large enough to amortise scheduling, small enough to balance.
const CHUNK: usize = 8192;

/// A reflection sample with its parameter-free geometry.
#[derive(Clone, Copy, Debug)]
pub struct ReflPoint {
    /// cos² of the half vector to the normal.
    pub hz2: f64,
    /// tan² theta_i and tan² theta_o, for G1.
    pub ti2: f64,
    pub to2: f64,
    /// 1 / (4 |iz oz|).
    pub inv4: f64,
    /// (1 − i·h)⁵, the Schlick factor.
    pub s5: f64,
    /// Measured BSDF.
    pub y: f64,
    /// Objective weight: solid angle × cos² theta_i × compression weight (× the noise factor
    /// when the fit is noise-weighted).
    pub w: f64,
    /// Solid angle alone (for data-space diagnostics).
    pub wsa: f64,
}

/// A transmission sample: the vectors (the half vector depends on eta) and G1 tangents.
#[derive(Clone, Copy, Debug)]
pub struct TransPoint {
    pub i: DVec3,
    pub o: DVec3,
    pub ti2: f64,
    pub to2: f64,
    /// 1 / |iz oz|.
    pub inv_izoz: f64,
    pub y: f64,
    pub w: f64,
    pub wsa: f64,
}

#[inline(always)]
fn g1t(t2: f64, a2: f64) -> f64 {
    2.0 / (1.0 + (1.0 + a2 * t2).sqrt())
}

#[inline(always)]
fn ggx(c2: f64, a2: f64) -> f64 {
    let t = c2 * (a2 - 1.0) + 1.0;
    a2 * FRAC_1_PI / (t * t)
}

impl ReflPoint {
    /// Builds from unit vectors (`iz * oz > 0`), value, and weights.
    pub fn new(i: DVec3, o: DVec3, y: f64, w: f64, wsa: f64) -> ReflPoint {
        let h = i + o;
        let nf = 1.0 / h.length();
        let wih = (i.dot(h) * nf).clamp(-1.0, 1.0);
        let hz = h.z * nf;
        let m = 1.0 - wih;
        ReflPoint {
            hz2: hz * hz,
            ti2: (1.0 - i.z * i.z) / (i.z * i.z),
            to2: (1.0 - o.z * o.z) / (o.z * o.z),
            inv4: 1.0 / (4.0 * (i.z * o.z).abs()),
            s5: m * m * m * m * m,
            y,
            w,
            wsa,
        }
    }

    /// The microfacet factor `L = D G1 G1 / (4 iz oz)` for `a2 = alpha_r²`.
    #[inline(always)]
    pub fn lobe(&self, a2: f64) -> f64 {
        let l = ggx(self.hz2, a2) * g1t(self.ti2, a2) * g1t(self.to2, a2) * self.inv4;
        if l.is_finite() {
            l
        } else {
            0.0
        }
    }

    /// The design row `[1/π, L, L·s5]`.
    #[inline(always)]
    pub fn row(&self, a2: f64) -> [f64; 3] {
        let l = self.lobe(a2);
        [FRAC_1_PI, l, l * self.s5]
    }
}

impl TransPoint {
    pub fn new(i: DVec3, o: DVec3, y: f64, w: f64, wsa: f64) -> TransPoint {
        TransPoint {
            i,
            o,
            ti2: (1.0 - i.z * i.z) / (i.z * i.z),
            to2: (1.0 - o.z * o.z) / (o.z * o.z),
            inv_izoz: 1.0 / (i.z * o.z).abs(),
            y,
            w,
            wsa,
        }
    }

    /// The transmission factor `T` (so that `f = K·T`) for `a2 = alpha_t²` and ratio `eta`,
    /// with `eta_i = 1`; exactly `WalterParams::eval_transmission / (kst (1 − f0t))`.
    #[inline(always)]
    pub fn lobe(&self, a2: f64, eta: f64) -> f64 {
        let h = -(self.i + eta * self.o);
        let nf = 1.0 / h.length();
        let wih = self.i.dot(h) * nf;
        let woh = self.o.dot(h) * nf;
        let hz = h.z * nf;
        let denom = wih + eta * woh;
        let m = 1.0 - wih;
        let fres = 1.0 - m * m * m * m * m;
        let t = (wih * woh).abs()
            * self.inv_izoz
            * eta
            * eta
            * fres
            * ggx(hz * hz, a2)
            * g1t(self.ti2, a2)
            * g1t(self.to2, a2)
            / (denom * denom);
        if t.is_finite() && t > 0.0 {
            t
        } else {
            0.0
        }
    }

    /// Cosine of the half vector to the normal for ratio `eta` (for peak-resolution checks).
    pub fn half_cos(&self, eta: f64) -> f64 {
        let h = -(self.i + eta * self.o);
        (h.z / h.length()).abs()
    }
}

/// Reflection normal equations at `alpha_r`, streamed in parallel.
pub fn refl_normal(pts: &[ReflPoint], alpha: f64) -> Normal<3> {
    let a2 = alpha * alpha;
    pts.par_chunks(CHUNK)
        .map(|c| {
            let mut n = Normal::<3>::default();
            for p in c {
                n.add(&p.row(a2), p.y, p.w);
            }
            n
        })
        .collect::<Vec<_>>()
        .iter()
        .fold(Normal::default(), |a, b| a.merge(b))
}

/// Transmission normal equations at `(alpha_t, eta)`.
pub fn trans_normal(pts: &[TransPoint], alpha: f64, eta: f64) -> Normal<1> {
    let a2 = alpha * alpha;
    pts.par_chunks(CHUNK)
        .map(|c| {
            // One unknown: accumulate the three sums directly.
            let (mut g, mut r, mut yy) = (0.0, 0.0, 0.0);
            for p in c {
                let t = p.lobe(a2, eta);
                let wt = p.w * t;
                g += wt * t;
                r += wt * p.y;
                yy += p.w * p.y * p.y;
            }
            Normal {
                g: [[g]],
                r: [r],
                yy,
            }
        })
        .collect::<Vec<_>>()
        .iter()
        .fold(Normal::default(), |a, b| a.merge(b))
}

/// Profile (variable-projection) objective of reflection: the weighted residual after the
/// exact NNLS solve, and the linear weights `[kd, a, b]`.
pub fn refl_profile(pts: &[ReflPoint], alpha: f64) -> (f64, [f64; 3]) {
    let n = refl_normal(pts, alpha);
    let (c, r) = n.solve_nonneg();
    (r, c)
}

/// Profile objective of transmission and the weight `K`.
pub fn trans_profile(pts: &[TransPoint], alpha: f64, eta: f64) -> (f64, f64) {
    let n = trans_normal(pts, alpha, eta);
    let (c, r) = n.solve_nonneg();
    (r, c[0])
}

/// Direct (not normal-equation) weighted residual of reflection for explicit linear weights;
/// used for reporting and for the cross-check with the scipy peer.
pub fn refl_residual(pts: &[ReflPoint], alpha: f64, c: [f64; 3]) -> f64 {
    let a2 = alpha * alpha;
    pts.par_chunks(CHUNK)
        .map(|ch| {
            ch.iter()
                .map(|p| {
                    let x = p.row(a2);
                    let r = p.y - (c[0] * x[0] + c[1] * x[1] + c[2] * x[2]);
                    p.w * r * r
                })
                .sum::<f64>()
        })
        .collect::<Vec<f64>>()
        .iter()
        .sum()
}

/// Direct weighted residual of transmission for an explicit `K`.
pub fn trans_residual(pts: &[TransPoint], alpha: f64, eta: f64, k: f64) -> f64 {
    let a2 = alpha * alpha;
    pts.par_chunks(CHUNK)
        .map(|ch| {
            ch.iter()
                .map(|p| {
                    let r = p.y - k * p.lobe(a2, eta);
                    p.w * r * r
                })
                .sum::<f64>()
        })
        .collect::<Vec<f64>>()
        .iter()
        .sum()
}

/// `(1/π)` exposed for the model value of a reflection point.
pub const INV_PI: f64 = 1.0 / PI;
