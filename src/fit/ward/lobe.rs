//! One Gaussian lobe of DSF, its volume (the hemisphere fraction table) and the DSF <-> BSDF
//! conversion every stage shares.

use crate::bsdf::geom::Dir;
use crate::bsdf::shirley_chiu;
use glam::DVec3;
use rayon::prelude::*;
use std::f64::consts::PI;

/// One isotropic Gaussian lobe of DSF: `peak * exp((dir . w - 1) / r2)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lobe {
    /// Centre direction (away from the surface, in the outgoing hemisphere).
    pub dir: Dir,
    /// Squared angular radius, radians^2 (the Gaussian sigma is about `sqrt(r2)`).
    pub r2: f64,
    /// DSF at the centre, 1/sr.
    pub peak: f64,
}

/// Integral of `exp((d . w - 1) / r2)` over the whole sphere: `2 pi r2 (1 - exp(-2 / r2))`.
pub fn volume_factor(r2: f64) -> f64 {
    2.0 * PI * r2 * (1.0 - (-2.0 / r2).exp())
}

/// Fraction of a lobe's sphere integral that falls in its own hemisphere, for a centre at
/// height `|z|` above the horizon. Volumes are counted in the hemisphere (where the BSDF
/// lives), so that lobes displaced toward the horizon keep their hemispherical integral:
/// without this, a broad lobe moving toward grazing would lose volume below the horizon and
/// interpolated hemispherical integrals would not be the blend of the vertices' ones.
///
/// Exact up to quadrature: on the circle `d . w = t` the part above the horizon is
/// `acos(-t sin(b) / (sqrt(1 - t^2) cos(b))) / pi` for elevation `b`; that is integrated
/// against `exp((t - 1) / r2)` with Simpson's rule in `s = (1 - t) / r2`.
pub fn hemisphere_fraction(abs_z: f64, r2: f64) -> f64 {
    let elevation = abs_z.clamp(0.0, 1.0).asin();
    let sigma = r2.sqrt();
    if elevation > 7.0 * sigma {
        return 1.0;
    }
    fraction_table().lookup(elevation, sigma)
}

/// [`hemisphere_fraction_exact`] tabulated on (elevation, ln sigma) and interpolated
/// bilinearly: interpolation creates thousands of lobes per incident direction, and the
/// quadrature per lobe dominated the cost of writing a tree. Rows (one sigma each) are filled
/// on first use: a material's lobes span a few of the 160, and the whole table is 10 million
/// quadrature nodes, a tenth of a fit's time when it was built at once.
pub(super) struct FractionTable {
    rows: Vec<std::sync::OnceLock<Box<[f64]>>>,
}

pub(super) const FT_ELEV: usize = 256;

pub(super) const FT_SIG: usize = 160;

pub(super) const FT_LN_MIN: f64 = -9.0; // sigma ~ 0.007 degrees

pub(super) const FT_LN_MAX: f64 = 0.5; // sigma ~ 95 degrees

impl FractionTable {
    fn new() -> FractionTable {
        FractionTable {
            rows: (0..FT_SIG).map(|_| std::sync::OnceLock::new()).collect(),
        }
    }
    fn sigma_of_row(j: usize) -> f64 {
        (FT_LN_MIN + (FT_LN_MAX - FT_LN_MIN) * j as f64 / (FT_SIG - 1) as f64).exp()
    }
    fn row(&self, j: usize) -> &[f64] {
        self.rows[j].get_or_init(|| {
            let sigma = Self::sigma_of_row(j);
            let nodes = FractionNodes::new(sigma * sigma);
            (0..FT_ELEV)
                .map(|i| {
                    // Elevation in units of sigma, 0..7 (beyond 7 sigma the fraction is 1).
                    let e = 7.0 * i as f64 / (FT_ELEV - 1) as f64 * sigma;
                    let z = e.min(std::f64::consts::FRAC_PI_2).sin();
                    nodes.fraction(z)
                })
                .collect()
        })
    }
    fn lookup(&self, elevation: f64, sigma: f64) -> f64 {
        let ls = sigma.ln().clamp(FT_LN_MIN, FT_LN_MAX);
        let fj = (ls - FT_LN_MIN) / (FT_LN_MAX - FT_LN_MIN) * (FT_SIG - 1) as f64;
        let j0 = (fj.floor() as usize).min(FT_SIG - 2);
        let tj = fj - j0 as f64;
        let at = |j: usize| {
            let sig = Self::sigma_of_row(j);
            let fi = (elevation / sig / 7.0 * (FT_ELEV - 1) as f64).min((FT_ELEV - 1) as f64);
            let i0 = (fi.floor() as usize).min(FT_ELEV - 2);
            let ti = fi - i0 as f64;
            let row = self.row(j);
            row[i0] * (1.0 - ti) + row[i0 + 1] * ti
        };
        (at(j0) * (1.0 - tj) + at(j0 + 1) * tj).clamp(0.0, 1.0)
    }
}

pub(super) fn fraction_table() -> &'static FractionTable {
    static TABLE: std::sync::OnceLock<FractionTable> = std::sync::OnceLock::new();
    TABLE.get_or_init(FractionTable::new)
}

/// The exact (quadrature) form of [`hemisphere_fraction`].
pub fn hemisphere_fraction_exact(abs_z: f64, r2: f64) -> f64 {
    FractionNodes::new(r2).fraction(abs_z)
}

/// The quadrature of [`hemisphere_fraction_exact`] for one lobe width: the nodes' circles
/// (`t`, `sqrt(1 - t^2)`) and weights do not depend on the elevation, so a table row (256
/// elevations of one width) computes them once, and each elevation adds only the visible
/// parts. The same operations in the same order as evaluating each point alone.
struct FractionNodes {
    r2: f64,
    /// Per node: the circle's cosine to the centre, its sine, and the weighted density.
    nodes: Vec<(f64, f64, f64)>,
    /// The sum of the weighted densities.
    den: f64,
}

impl FractionNodes {
    fn new(r2: f64) -> FractionNodes {
        let smax = (2.0 / r2).min(40.0);
        // Substituting s = smax x^2 crowds the nodes near s = 0, where the visible part of
        // the circle changes fastest for a centre near the horizon.
        let n = 256usize;
        let h = 1.0 / n as f64;
        let mut den = 0.0;
        let nodes = (0..=n)
            .map(|k| {
                let x = k as f64 * h;
                let sv = smax * x * x;
                let t = 1.0 - sv * r2;
                let st = (1.0 - t * t).max(0.0).sqrt();
                let wgt = if k == 0 || k == n {
                    1.0
                } else if k % 2 == 1 {
                    4.0
                } else {
                    2.0
                };
                let e = fast_exp(-sv) * x * wgt;
                den += e;
                (t, st, e)
            })
            .collect();
        FractionNodes { r2, nodes, den }
    }

    /// The fraction above the horizon for a centre at `abs_z` (the sine of its elevation).
    fn fraction(&self, abs_z: f64) -> f64 {
        let sb = abs_z.clamp(0.0, 1.0);
        let cb = (1.0 - sb * sb).sqrt();
        let elevation = sb.asin();
        if elevation > 7.0 * self.r2.sqrt() {
            return 1.0;
        }
        let mut num = 0.0;
        for &(t, st, e) in &self.nodes {
            let above = if t * sb >= st * cb {
                1.0
            } else if -t * sb >= st * cb {
                0.0
            } else {
                (-t * sb / (st * cb)).clamp(-1.0, 1.0).acos() / PI
            };
            num += e * above;
        }
        if self.den > 0.0 {
            (num / self.den).clamp(0.0, 1.0)
        } else {
            1.0
        }
    }
}

impl Lobe {
    /// The lobe with the given centre and radius whose hemisphere integral is `volume`.
    pub fn from_volume(dir: Dir, r2: f64, volume: f64) -> Lobe {
        Lobe {
            dir,
            r2,
            peak: volume / (volume_factor(r2) * hemisphere_fraction(dir.z().abs(), r2)),
        }
    }
    /// DSF contributed toward `w`.
    #[inline]
    pub fn value(&self, w: DVec3) -> f64 {
        let e = (self.dir.vec().dot(w) - 1.0) / self.r2;
        if e < -40.0 {
            0.0
        } else if e <= 0.0 {
            // Always the case for a unit `w`; libm's exp was a third of the lobe fit's time.
            self.peak * fast_exp(e)
        } else {
            self.peak * e.exp()
        }
    }
    /// Integral over the lobe's own hemisphere (what transport moves).
    pub fn volume(&self) -> f64 {
        self.peak * volume_factor(self.r2) * hemisphere_fraction(self.dir.z().abs(), self.r2)
    }
    /// Full width at half maximum of the lobe, radians.
    pub fn fwhm(&self) -> f64 {
        // exp((cos g - 1)/r2) = 1/2  =>  cos g = 1 - r2 ln 2.
        2.0 * (1.0 - self.r2 * std::f64::consts::LN_2)
            .clamp(-1.0, 1.0)
            .acos()
    }
}

/// DSF of a lobe list toward `w`.
#[inline]
pub fn dsf(lobes: &[Lobe], w: DVec3) -> f64 {
    lobes.iter().map(|l| l.value(w)).sum()
}

/// The cosine to a lobe's centre below which its exponent `(cos - 1) / r2` is below `e_min`
/// whatever the rounding (a relative margin far above it): there the lobe is certainly
/// dropped, and it costs a dot product instead of a division and an `exp`.
pub(crate) fn far_cosine(r2: f64, e_min: f64) -> f64 {
    1.0 + e_min * r2 * (1.0 + 1e-9) - 1e-12
}

/// [`dsf`] subtracted from `resid` at every direction of `pts`, term for term the same
/// values (a lobe past its [`far_cosine`] is exactly 0 in [`Lobe::value`] too), in parallel.
/// The fit subtracts a few dozen narrow lobes from ~80,000 samples, most of them far from
/// most lobes.
pub(crate) fn subtract_dsf(lobes: &[Lobe], pts: &[DVec3], resid: &mut [f64]) {
    let far: Vec<f64> = lobes.iter().map(|l| far_cosine(l.r2, -40.0)).collect();
    resid
        .par_iter_mut()
        .zip(pts.par_iter())
        .for_each(|(r, &w)| {
            *r -= lobes
                .iter()
                .zip(&far)
                .map(|(l, &f)| {
                    if l.dir.vec().dot(w) < f {
                        0.0
                    } else {
                        l.value(w)
                    }
                })
                .sum::<f64>();
        });
}

/// The factor between BSDF and DSF toward a direction of height `z`: `0.98 |z| + 0.02`,
/// RADIANCE's regularised cosine (REFERENCE §5). Samples are multiplied by it before the
/// lobes are fitted and the lobes' sum is divided by it, so the two conversions cancel
/// exactly: with the plain cosine on one side and the regularised one on the other, a
/// Lambertian came back 17% low at 85 degrees, and dividing by the plain cosine would turn
/// the lobes' small errors near the horizon into large ones.
#[inline]
pub fn dsf_weight(z: f64) -> f64 {
    0.98 * z.abs() + 0.02
}

/// DSF to BSDF (the inverse of multiplying a BSDF by [`dsf_weight`]).
#[inline]
pub fn dsf_to_bsdf(dsf: f64, w: DVec3) -> f64 {
    dsf / dsf_weight(w.z)
}

/// Lambert azimuthal (equal-area) then Shirley-Chiu: a point on `[0,1]^2` where equal areas
/// are equal solid angles (the hemisphere is 2 pi).
pub(crate) fn to_square(w: DVec3) -> (f64, f64) {
    let s = (1.0 + w.z.abs()).sqrt();
    shirley_chiu::disk_to_square((w.x / s).clamp(-1.0, 1.0), (w.y / s).clamp(-1.0, 1.0))
}

/// Inverse of [`to_square`] in the hemisphere of sign `zsign`.
pub(crate) fn from_square(sx: f64, sy: f64, zsign: f64) -> DVec3 {
    let (x, y) = shirley_chiu::square_to_disk(sx, sy);
    let rho2 = (x * x + y * y).min(1.0);
    // |z| = 1 - rho^2 for the Lambert map with radius 1 at the horizon.
    let z = 1.0 - rho2;
    let k = (1.0 + z).sqrt();
    let v = DVec3::new(x * k, y * k, zsign * z);
    v.normalize_or(DVec3::new(0.0, 0.0, zsign))
}

/// `exp(x)` for `x` in `[-59 ln 2, 0]` (lobe exponents above their cut-offs), to ~3e-9 relative: Cody-Waite reduction by ln 2 and a
/// degree-7 Taylor polynomial, then the power of two set in the exponent bits. The lobe sums
/// of tree output spent 2/3 of their time in libm's `exp` (call and wrapper).
#[inline]
pub(crate) fn fast_exp(x: f64) -> f64 {
    // Round to nearest by the 1.5 * 2^52 trick (f64::round is a libm call here).
    const SHIFT: f64 = 6_755_399_441_055_744.0;
    let k = (x * std::f64::consts::LOG2_E + SHIFT) - SHIFT;
    let r = x - k * std::f64::consts::LN_2;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    // k is in [-59, 0] here, far from the exponent's range limits.
    p * f64::from_bits(((k as i64 + 1023) as u64) << 52)
}
