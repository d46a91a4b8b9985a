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
//! Each evaluation streams the points in chunks into the ≤3×3 normal equations and solves them
//! by exact NNLS ([`super::nnls`]): no buffer proportional to the sample count is allocated per
//! evaluation. The chunks run in parallel ([`Threads::Many`], a search on all samples) or on
//! the calling thread ([`Threads::One`], searches on subsamples side by side); either way the
//! chunk partial sums (one small entry per 8192 samples) are added in chunk order, so the
//! result does not depend on thread scheduling and a fit is bit-for-bit reproducible for a
//! given seed. The lobes evaluate two samples per SSE2 instruction on x86-64 (the `lanes`
//! module), each lane exactly the scalar form.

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

/// `1 + sqrt(1 + alpha² tan²)`: Smith's G1 for GGX is `2 / that`. The lobes multiply the
/// denominators and divide once (division and square root bound the evaluation's speed).
#[inline(always)]
fn g1_den(t2: f64, a2: f64) -> f64 {
    1.0 + (1.0 + a2 * t2).sqrt()
}

/// `4 alpha² / π`: GGX's numerator times the two G1 numerators.
#[inline(always)]
fn lobe_num(a2: f64) -> f64 {
    4.0 * a2 * FRAC_1_PI
}

/// Two f64 lanes of an SSE2 register with the arithmetic operators, for the two-sample lobes.
#[cfg(target_arch = "x86_64")]
mod lanes {
    use std::arch::x86_64::*;
    use std::ops::{Add, Div, Mul, Neg, Sub};

    #[derive(Clone, Copy)]
    pub struct F2(__m128d);

    impl F2 {
        #[inline(always)]
        pub fn new(a: f64, b: f64) -> F2 {
            // SAFETY: SSE2 is part of the x86-64 baseline, so these instructions always exist.
            unsafe { F2(_mm_set_pd(b, a)) }
        }
        #[inline(always)]
        pub fn splat(v: f64) -> F2 {
            // SAFETY: SSE2 is part of the x86-64 baseline, so these instructions always exist.
            unsafe { F2(_mm_set1_pd(v)) }
        }
        #[inline(always)]
        pub fn sqrt(self) -> F2 {
            // SAFETY: SSE2 is part of the x86-64 baseline, so these instructions always exist.
            unsafe { F2(_mm_sqrt_pd(self.0)) }
        }
        /// |x|: the sign bit cleared.
        #[inline(always)]
        pub fn abs(self) -> F2 {
            // SAFETY: SSE2 is part of the x86-64 baseline, so these instructions always exist.
            unsafe { F2(_mm_andnot_pd(_mm_set1_pd(-0.0), self.0)) }
        }
        #[inline(always)]
        pub fn of(v: [f64; 2]) -> F2 {
            F2::new(v[0], v[1])
        }
        /// Each lane where it is finite and above 0, else 0 (NaN fails both comparisons).
        #[inline(always)]
        pub fn positive_finite(self) -> F2 {
            // SAFETY: SSE2 is part of the x86-64 baseline, so these instructions always exist.
            unsafe {
                let ok = _mm_and_pd(
                    _mm_cmpgt_pd(self.0, _mm_setzero_pd()),
                    _mm_cmplt_pd(self.0, _mm_set1_pd(f64::INFINITY)),
                );
                F2(_mm_and_pd(ok, self.0))
            }
        }
        #[inline(always)]
        pub fn lanes(self) -> [f64; 2] {
            // SAFETY: SSE2 is part of the x86-64 baseline, so these instructions always exist.
            unsafe {
                [
                    _mm_cvtsd_f64(self.0),
                    _mm_cvtsd_f64(_mm_unpackhi_pd(self.0, self.0)),
                ]
            }
        }
    }

    /// One element-wise operator on both lanes.
    macro_rules! lane_op {
        ($trait:ident, $method:ident, $intrinsic:ident) => {
            impl $trait for F2 {
                type Output = F2;
                #[inline(always)]
                fn $method(self, o: F2) -> F2 {
                    // SAFETY: SSE2 is part of the x86-64 baseline, so these instructions always
                    // exist.
                    unsafe { F2($intrinsic(self.0, o.0)) }
                }
            }
        };
    }
    lane_op!(Add, add, _mm_add_pd);
    lane_op!(Sub, sub, _mm_sub_pd);
    lane_op!(Mul, mul, _mm_mul_pd);
    lane_op!(Div, div, _mm_div_pd);

    impl Neg for F2 {
        type Output = F2;
        /// The sign bit flipped, as scalar negation does (−0 and NaN included).
        #[inline(always)]
        fn neg(self) -> F2 {
            // SAFETY: SSE2 is part of the x86-64 baseline, so these instructions always exist.
            unsafe { F2(_mm_xor_pd(self.0, _mm_set1_pd(-0.0))) }
        }
    }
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
        // D = a2 / (π t²) with t = hz² (a2 − 1) + 1, times 2/g1_den twice, times inv4.
        let t = self.hz2 * (a2 - 1.0) + 1.0;
        let l = lobe_num(a2) * self.inv4 / (t * t * g1_den(self.ti2, a2) * g1_den(self.to2, a2));
        if l.is_finite() {
            l
        } else {
            0.0
        }
    }

    /// [`ReflPoint::lobe`] of two points in the two lanes of SSE2 registers (as
    /// [`TransPoint::lobe_pair`]): each lane is the scalar value, bit for bit.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    pub fn lobe_pair(p: &ReflPoint, q: &ReflPoint, a2: f64) -> [f64; 2] {
        use lanes::F2;
        let one = F2::splat(1.0);
        let a = F2::splat(a2);
        let t = F2::new(p.hz2, q.hz2) * F2::splat(a2 - 1.0) + one;
        let gi = one + (one + a * F2::new(p.ti2, q.ti2)).sqrt();
        let go = one + (one + a * F2::new(p.to2, q.to2)).sqrt();
        let l = F2::splat(lobe_num(a2)) * F2::new(p.inv4, q.inv4) / (t * t * gi * go);
        l.lanes().map(|l| if l.is_finite() { l } else { 0.0 })
    }

    /// [`ReflPoint::lobe`] of two points (other targets: one after the other).
    #[cfg(not(target_arch = "x86_64"))]
    #[inline(always)]
    pub fn lobe_pair(p: &ReflPoint, q: &ReflPoint, a2: f64) -> [f64; 2] {
        [p.lobe(a2), q.lobe(a2)]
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
        // With the unnormalised half vector h = −(i + eta o), hh = h·h: the cosines are
        // i·h/|h|, o·h/|h|, h_z/|h|, and the model's denominator wih + eta woh is
        // (i + eta o)·h/|h| = −|h| for unit i and o. So |wih woh| / denom² = |i·h o·h| / hh²,
        // and D's t = (h_z² (a2 − 1) + hh) / hh brings hh² back: both cancel. Only the Fresnel
        // factor needs wih itself. One division and three roots.
        let h = -(self.i + eta * self.o);
        let hh = h.length_squared();
        let ih = self.i.dot(h);
        let oh = self.o.dot(h);
        let wih = ih / hh.sqrt();
        let m = 1.0 - wih;
        let fres = 1.0 - m * m * m * m * m;
        let tt = h.z * h.z * (a2 - 1.0) + hh;
        let t = (ih * oh).abs() * self.inv_izoz * eta * eta * fres * lobe_num(a2)
            / (tt * tt * g1_den(self.ti2, a2) * g1_den(self.to2, a2));
        if t.is_finite() && t > 0.0 {
            t
        } else {
            0.0
        }
    }

    /// [`TransPoint::lobe`] of two points at once (checked against the scalar form): on
    /// x86-64 [`TransPoint::lobe_lanes`], elsewhere one after the other.
    #[cfg(test)]
    pub fn lobe_pair(p: &TransPoint, q: &TransPoint, a2: f64, eta: f64) -> [f64; 2] {
        #[cfg(target_arch = "x86_64")]
        {
            Self::lobe_lanes(p, q, a2, eta).lanes()
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            [p.lobe(a2, eta), q.lobe(a2, eta)]
        }
    }

    /// [`TransPoint::lobe`] of two points at once, the same operations in the same order on
    /// the two lanes of SSE2 registers (x86-64's baseline): the divisions and square roots
    /// bound the scalar loop, and each packed one does two. Each lane's value is the scalar
    /// one, bit for bit (IEEE operations are correctly rounded either way).
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    fn lobe_lanes(p: &TransPoint, q: &TransPoint, a2: f64, eta: f64) -> lanes::F2 {
        use lanes::F2;
        let l = F2::new;
        let c = F2::splat;
        let e = c(eta);
        let (ix, iy, iz) = (l(p.i.x, q.i.x), l(p.i.y, q.i.y), l(p.i.z, q.i.z));
        let (ox, oy, oz) = (l(p.o.x, q.o.x), l(p.o.y, q.o.y), l(p.o.z, q.o.z));
        let hx = -(ix + e * ox);
        let hy = -(iy + e * oy);
        let hz = -(iz + e * oz);
        let hh = hx * hx + hy * hy + hz * hz;
        let ih = ix * hx + iy * hy + iz * hz;
        let oh = ox * hx + oy * hy + oz * hz;
        let wih = ih / hh.sqrt();
        let one = c(1.0);
        let m = one - wih;
        let fres = one - m * m * m * m * m;
        let tt = hz * hz * c(a2 - 1.0) + hh;
        let gi = one + (one + c(a2) * l(p.ti2, q.ti2)).sqrt();
        let go = one + (one + c(a2) * l(p.to2, q.to2)).sqrt();
        let t = (ih * oh).abs() * l(p.inv_izoz, q.inv_izoz) * e * e * fres * c(lobe_num(a2))
            / (tt * tt * gi * go);
        t.positive_finite()
    }

    /// Cosine of the half vector to the normal for ratio `eta` (for peak-resolution checks).
    pub fn half_cos(&self, eta: f64) -> f64 {
        let h = -(self.i + eta * self.o);
        (h.z / h.length()).abs()
    }
}

/// How one evaluation uses the threads: its chunks in parallel (a search on all samples), or
/// on the calling thread (searches on subsamples run side by side, one per thread). Both add
/// the same chunk sums in the same order, so the value is the same bit for bit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Threads {
    Many,
    One,
}

/// `f` of each `CHUNK` of `pts`, in chunk order.
fn per_chunk<T: Sync, R: Send>(
    pts: &[T],
    threads: Threads,
    f: impl Fn(&[T]) -> R + Sync + Send,
) -> Vec<R> {
    match threads {
        Threads::Many => pts.par_chunks(CHUNK).map(f).collect(),
        Threads::One => pts.chunks(CHUNK).map(f).collect(),
    }
}

/// Reflection normal equations at `alpha_r`.
pub fn refl_normal(pts: &[ReflPoint], alpha: f64, threads: Threads) -> Normal<3> {
    let a2 = alpha * alpha;
    per_chunk(pts, threads, |c| refl_sums(c, a2))
        .iter()
        .fold(Normal::default(), |a, b| a.merge(b))
}

/// One chunk's reflection normal equations. On x86-64 the even and the odd samples are
/// accumulated in the two lanes (the products of [`Normal::add`], lane by lane) and the lanes
/// added at the end: a fixed order, independent of threads.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn refl_sums(c: &[ReflPoint], a2: f64) -> Normal<3> {
    use lanes::F2;
    let z = F2::splat(0.0);
    let x0 = F2::splat(FRAC_1_PI);
    let (mut g00, mut g01, mut g02, mut g11, mut g12, mut g22) = (z, z, z, z, z, z);
    let (mut r0, mut r1, mut r2, mut yy) = (z, z, z, z);
    let pairs = c.chunks_exact(2);
    let rest = pairs.remainder();
    for pair in pairs {
        let (p, q) = (&pair[0], &pair[1]);
        let x1 = F2::of(ReflPoint::lobe_pair(p, q, a2));
        let x2 = x1 * F2::new(p.s5, q.s5);
        let (w, y) = (F2::new(p.w, q.w), F2::new(p.y, q.y));
        let wa = w * x0;
        r0 = r0 + wa * y;
        g00 = g00 + wa * x0;
        g01 = g01 + wa * x1;
        g02 = g02 + wa * x2;
        let wa = w * x1;
        r1 = r1 + wa * y;
        g11 = g11 + wa * x1;
        g12 = g12 + wa * x2;
        let wa = w * x2;
        r2 = r2 + wa * y;
        g22 = g22 + wa * x2;
        yy = yy + w * y * y;
    }
    let sum = |v: F2| {
        let [a, b] = v.lanes();
        a + b
    };
    let mut n = Normal {
        g: [
            [sum(g00), sum(g01), sum(g02)],
            [0.0, sum(g11), sum(g12)],
            [0.0, 0.0, sum(g22)],
        ],
        r: [sum(r0), sum(r1), sum(r2)],
        yy: sum(yy),
    };
    for p in rest {
        n.add(&p.row(a2), p.y, p.w);
    }
    n
}

/// One chunk's reflection normal equations, in sample order (other targets).
#[cfg(not(target_arch = "x86_64"))]
#[inline(always)]
fn refl_sums(c: &[ReflPoint], a2: f64) -> Normal<3> {
    let mut n = Normal::<3>::default();
    for p in c {
        n.add(&p.row(a2), p.y, p.w);
    }
    n
}

/// Transmission normal equations at `(alpha_t, eta)`.
pub fn trans_normal(pts: &[TransPoint], alpha: f64, eta: f64, threads: Threads) -> Normal<1> {
    let a2 = alpha * alpha;
    per_chunk(pts, threads, |c| {
        // One unknown: accumulate the three sums directly.
        let (g, r, yy) = trans_sums(c, a2, eta);
        Normal {
            g: [[g]],
            r: [r],
            yy,
        }
    })
    .iter()
    .fold(Normal::default(), |a, b| a.merge(b))
}

/// `(Σ w T², Σ w T y, Σ w y²)` over one chunk. On x86-64 the even and the odd samples are
/// summed in the two lanes and the lanes added at the end (a fixed order, so the sums do not
/// depend on threads either).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn trans_sums(c: &[TransPoint], a2: f64, eta: f64) -> (f64, f64, f64) {
    use lanes::F2;
    let zero = F2::splat(0.0);
    let (mut g, mut r, mut yy) = (zero, zero, zero);
    let pairs = c.chunks_exact(2);
    let rest = pairs.remainder();
    for pair in pairs {
        let (p, q) = (&pair[0], &pair[1]);
        let t = TransPoint::lobe_lanes(p, q, a2, eta);
        let (w, y) = (F2::new(p.w, q.w), F2::new(p.y, q.y));
        let wt = w * t;
        g = g + wt * t;
        r = r + wt * y;
        yy = yy + w * y * y;
    }
    let ([g0, g1], [r0, r1], [y0, y1]) = (g.lanes(), r.lanes(), yy.lanes());
    trans_sums_from(rest, a2, eta, (g0 + g1, r0 + r1, y0 + y1))
}

/// `(Σ w T², Σ w T y, Σ w y²)` over one chunk, in sample order (other targets).
#[cfg(not(target_arch = "x86_64"))]
#[inline(always)]
fn trans_sums(c: &[TransPoint], a2: f64, eta: f64) -> (f64, f64, f64) {
    trans_sums_from(c, a2, eta, (0.0, 0.0, 0.0))
}

/// `start` plus the three transmission sums over `c`, one sample after another: the whole
/// chunk on other targets, the odd sample left after the lanes on x86-64.
#[inline(always)]
fn trans_sums_from(
    c: &[TransPoint],
    a2: f64,
    eta: f64,
    (mut g, mut r, mut yy): (f64, f64, f64),
) -> (f64, f64, f64) {
    for p in c {
        let t = p.lobe(a2, eta);
        let wt = p.w * t;
        g += wt * t;
        r += wt * p.y;
        yy += p.w * p.y * p.y;
    }
    (g, r, yy)
}

/// Profile (variable-projection) objective of reflection: the weighted residual after the
/// exact NNLS solve, and the linear weights `[kd, a, b]`.
pub fn refl_profile(pts: &[ReflPoint], alpha: f64, threads: Threads) -> (f64, [f64; 3]) {
    let n = refl_normal(pts, alpha, threads);
    let (c, r) = n.solve_nonneg();
    (r, c)
}

/// Profile objective of transmission and the weight `K`.
pub fn trans_profile(pts: &[TransPoint], alpha: f64, eta: f64, threads: Threads) -> (f64, f64) {
    let n = trans_normal(pts, alpha, eta, threads);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::geom::Angles;
    use crate::bsdf::walter::WalterParams;

    /// The lobes' one-division forms are the model's own values, to rounding.
    #[test]
    fn lobes_are_the_models_values() {
        let p = WalterParams {
            kd: 0.1,
            ksr: 0.7,
            f0r: 0.04,
            alpha_r: 0.13,
            kst: 0.8,
            eta_i: 1.0,
            eta_o: 1.45,
            f0t: 0.034,
            alpha_t: 0.27,
        };
        let mut checked = 0;
        for ti in [0.0, 20.0, 45.0, 70.0, 84.0] {
            let i = Angles::new(ti, 0.0).dir().vec();
            for to in [1.0, 15.0, 40.0, 65.0, 84.5, 95.0, 120.0, 150.0, 179.0] {
                for po in [0.0, 35.0, 90.0, 180.0, 300.0] {
                    let o = Angles::new(to, po).dir().vec();
                    let (want, got) = if i.z * o.z > 0.0 {
                        let q = ReflPoint::new(i, o, 0.0, 1.0, 1.0);
                        let x = q.row(p.alpha_r * p.alpha_r);
                        let c = [p.kd, p.ksr * p.f0r, p.ksr * (1.0 - p.f0r)];
                        let m = c[0] * x[0] + c[1] * x[1] + c[2] * x[2];
                        (p.eval_reflection(i, o), m)
                    } else {
                        let q = TransPoint::new(i, o, 0.0, 1.0, 1.0);
                        let k = p.kst * (1.0 - p.f0t);
                        (
                            p.eval_transmission(i, o),
                            k * q.lobe(p.alpha_t * p.alpha_t, p.eta_o),
                        )
                    };
                    assert!(
                        (got - want).abs() <= 1e-12 * want.abs() + 1e-300,
                        "theta_i {ti} out ({to}, {po}): {got} vs {want}"
                    );
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, 5 * 9 * 5);
    }

    /// The lane sums are the plain sample-order sums to rounding, for any chunk length (odd
    /// remainders included), and the same bits on one thread as on many.
    #[test]
    fn lane_sums_are_the_plain_sums() {
        let mut k = 0u64;
        let mut next = || {
            k += 1;
            crate::rng::unit_open(crate::rng::hash(&[k]))
        };
        for n in [1usize, 2, 3, 17, 8193, 20_001] {
            let mut refl = Vec::new();
            let mut trans = Vec::new();
            for _ in 0..n {
                let i = Angles::new(80.0 * next(), 360.0 * next()).dir().vec();
                let o = Angles::new(85.0 * next(), 360.0 * next()).dir().vec();
                let (y, w) = (next(), next());
                refl.push(ReflPoint::new(i, o, y, w, w));
                trans.push(TransPoint::new(i, DVec3::new(o.x, o.y, -o.z), y, w, w));
            }
            let (alpha, eta) = (0.2, 1.4);
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1e-300);
            let mut want = Normal::<3>::default();
            for p in &refl {
                want.add(&p.row(alpha * alpha), p.y, p.w);
            }
            let got = refl_normal(&refl, alpha, Threads::One);
            let many = refl_normal(&refl, alpha, Threads::Many);
            for a in 0..3 {
                assert!(close(got.r[a], want.r[a]), "n {n} r{a}");
                for b in a..3 {
                    assert!(close(got.g[a][b], want.g[a][b]), "n {n} g{a}{b}");
                    assert_eq!(got.g[a][b].to_bits(), many.g[a][b].to_bits());
                }
            }
            assert!(close(got.yy, want.yy));
            let (mut g, mut r, mut yy) = (0.0, 0.0, 0.0);
            for p in &trans {
                let t = p.lobe(alpha * alpha, eta);
                g += p.w * t * t;
                r += p.w * t * p.y;
                yy += p.w * p.y * p.y;
            }
            let got = trans_normal(&trans, alpha, eta, Threads::One);
            let many = trans_normal(&trans, alpha, eta, Threads::Many);
            assert!(
                close(got.g[0][0], g) && close(got.r[0], r) && close(got.yy, yy),
                "n {n}"
            );
            assert_eq!(got.g[0][0].to_bits(), many.g[0][0].to_bits());
            assert!(n < 17 || g > 0.0, "n {n}: some transmission");
        }
    }

    /// The two-lane lobes are the scalar ones bit for bit, on every pair of a spread of
    /// directions, NaN and infinities included (both give 0).
    #[test]
    fn lobe_pair_is_the_scalar_lobe() {
        let mut pts = Vec::new();
        for ti in [0.0, 33.0, 80.0, 89.9] {
            let i = Angles::new(ti, 0.0).dir().vec();
            for to in [90.1, 100.0, 135.0, 179.0, 180.0] {
                for po in [0.0, 10.0, 180.0, 270.0] {
                    let o = Angles::new(to, po).dir().vec();
                    pts.push(TransPoint::new(i, o, 0.1, 1.0, 1.0));
                }
            }
        }
        let mut odd = TransPoint::new(pts[0].i, pts[0].o, 0.1, 1.0, 1.0);
        odd.inv_izoz = f64::INFINITY;
        pts.push(odd);
        odd.i = DVec3::new(f64::NAN, 0.0, 1.0);
        pts.push(odd);
        let mut refl = Vec::new();
        for p in &pts {
            let i = p.i;
            let o = DVec3::new(p.o.x, p.o.y, -p.o.z);
            refl.push(ReflPoint::new(i, o, 0.1, 1.0, 1.0));
        }
        for a2 in [0.09, 2.25e-6, 0.8] {
            for p in &refl {
                for q in &refl {
                    let pair = ReflPoint::lobe_pair(p, q, a2);
                    assert_eq!(pair[0].to_bits(), p.lobe(a2).to_bits());
                    assert_eq!(pair[1].to_bits(), q.lobe(a2).to_bits());
                }
            }
        }
        for (a2, eta) in [(0.09, 1.5), (2.25e-6, 1.001), (0.8, 3.0)] {
            for p in &pts {
                for q in &pts {
                    let pair = TransPoint::lobe_pair(p, q, a2, eta);
                    assert_eq!(pair[0].to_bits(), p.lobe(a2, eta).to_bits());
                    assert_eq!(pair[1].to_bits(), q.lobe(a2, eta).to_bits());
                }
            }
        }
    }
}
