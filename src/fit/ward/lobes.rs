//! Gaussian lobes fitted to one incident direction's irregular samples.
//!
//! The representation is RADIANCE's (REFERENCE §5): the DSF (BSDF times |cos theta_out|) is a
//! sum of isotropic lobes `peak * exp((d . w - 1) / r^2)`. How the lobes are found is goniod's
//! own, because RADIANCE's 256-grid quadtree with `r = 2 * cell width` flattens every peak that
//! is narrower than a few cells:
//!
//! 1. **Peaks.** The largest residual sample seeds a peak. A log-quadratic least-squares fit on
//!    the samples above a fifth of its height gives centre, width and height; a damped
//!    Gauss-Newton fit on the raw samples within 3.5 widths (with a local constant background)
//!    refines them. An elongated peak (its log-quadratic ellipse at least 1.25:1) becomes a
//!    chain of narrower isotropic lobes along its long axis where that halves the error
//!    ([`elongate`]). The peak is subtracted and the next one is sought, so a non-Gaussian
//!    peak (a GGX tail) becomes a few lobes. The search stops when the next candidate is not
//!    clearly above its surroundings and the noise.
//! 2. **Tails.** Around the strongest peak a ladder of broader and narrower isotropic lobes
//!    is offered, and all peak heights are refitted with it by non-negative least squares in
//!    relative error ([`fit_tails`]): a microfacet (GGX) peak's power-law tail, which the
//!    Gaussian peaks miss by 2-6x, is then followed by lobes instead of being smeared by the
//!    background grid. Kept only where it clearly improves the fit (a Gaussian beam keeps its
//!    peak lobes as they were).
//! 3. **Background.** What remains is averaged on an equal-solid-angle grid (Lambert azimuthal
//!    then Shirley-Chiu), so noise and small negative values average out; cells without
//!    samples (the sample holder, the retro-reflection blind zone) are filled from their
//!    neighbours for a few cells, beyond that left empty. A quadtree merges smooth blocks and
//!    each block becomes one broad lobe carrying exactly the block's integral.
//!
//! Every lobe's volume (integral over the sphere) is what the mass transport moves.

use super::interp::{fast_exp, LobeField};
use super::WardError;
use crate::bsdf::geom::{Component, Dir};
use crate::bsdf::measured::IncidentSet;
use crate::bsdf::shirley_chiu;
use glam::DVec3;
use rayon::prelude::*;
use serde::Serialize;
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
struct FractionTable {
    rows: Vec<std::sync::OnceLock<Box<[f64]>>>,
}

const FT_ELEV: usize = 256;
const FT_SIG: usize = 160;
const FT_LN_MIN: f64 = -9.0; // sigma ~ 0.007 degrees
const FT_LN_MAX: f64 = 0.5; // sigma ~ 95 degrees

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
            (0..FT_ELEV)
                .map(|i| {
                    // Elevation in units of sigma, 0..7 (beyond 7 sigma the fraction is 1).
                    let e = 7.0 * i as f64 / (FT_ELEV - 1) as f64 * sigma;
                    let z = e.min(std::f64::consts::FRAC_PI_2).sin();
                    hemisphere_fraction_exact(z, sigma * sigma)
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

fn fraction_table() -> &'static FractionTable {
    static TABLE: std::sync::OnceLock<FractionTable> = std::sync::OnceLock::new();
    TABLE.get_or_init(FractionTable::new)
}

/// The exact (quadrature) form of [`hemisphere_fraction`].
pub fn hemisphere_fraction_exact(abs_z: f64, r2: f64) -> f64 {
    let sb = abs_z.clamp(0.0, 1.0);
    let cb = (1.0 - sb * sb).sqrt();
    let elevation = sb.asin();
    if elevation > 7.0 * r2.sqrt() {
        return 1.0;
    }
    let smax = (2.0 / r2).min(40.0);
    // Substituting s = smax x^2 crowds the nodes near s = 0, where the visible part of the
    // circle changes fastest for a centre near the horizon.
    let n = 256usize;
    let h = 1.0 / n as f64;
    let (mut num, mut den) = (0.0, 0.0);
    for k in 0..=n {
        let x = k as f64 * h;
        let sv = smax * x * x;
        let t = 1.0 - sv * r2;
        let st = (1.0 - t * t).max(0.0).sqrt();
        let above = if t * sb >= st * cb {
            1.0
        } else if -t * sb >= st * cb {
            0.0
        } else {
            (-t * sb / (st * cb)).clamp(-1.0, 1.0).acos() / PI
        };
        let wgt = if k == 0 || k == n {
            1.0
        } else if k % 2 == 1 {
            4.0
        } else {
            2.0
        };
        let e = fast_exp(-sv) * x * wgt;
        num += e * above;
        den += e;
    }
    if den > 0.0 {
        (num / den).clamp(0.0, 1.0)
    } else {
        1.0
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

/// How to fit lobes; the defaults suit pgII scans (paths ~3 degrees apart).
#[derive(Clone, Debug, Serialize)]
pub struct LobeOptions {
    /// Most peak lobes per incident direction.
    pub max_peaks: usize,
    /// Background grid cells per side of the Shirley-Chiu square (a power of two). 32 gives
    /// ~4.5 degree cells, wider than the path spacing so every cell holds samples.
    pub background_res: usize,
    /// Relative spread below which a 2x2 block of background cells merges into one lobe.
    pub merge_tolerance: f64,
    /// A peak candidate must exceed its surroundings by this factor of their level.
    pub peak_contrast: f64,
    /// Smallest lobe sigma, degrees (the instrument's angular precision).
    pub min_sigma_deg: f64,
    /// Largest peak-lobe sigma, degrees: anything broader is background, and letting a
    /// "peak" grow without bound lets it swallow the diffuse part.
    pub max_sigma_deg: f64,
    /// Most background lobes: the merge tolerance grows until the quadtree has at most this
    /// many leaves, which bounds the transport problems (their cost grows with the square).
    /// 160 keeps transport and trees quick; 400 resolves a refracted lobe's far tail better
    /// (frosted-glass bench, TT3 -g 6 log_rms 0.089 / 0.075 at 160, 0.073 / 0.061 at 400, at
    /// 1.5x the fit time there, but up to 10x on smooth noise-free backgrounds, which then
    /// merge less).
    pub max_background: usize,
    /// Widths of the tail lobes tried around the strongest peak (0: no tail lobes). A
    /// microfacet (GGX) lobe falls off as a power of the angle, far slower than a Gaussian;
    /// a ladder of broader lobes (sigma growing by [`TAIL_RATIO`] per rung) around it,
    /// weighted by non-negative least squares in relative error, follows that tail where
    /// the background grid's coarse blocks would smear it (see [`fit_tails`]).
    pub tail_widths: usize,
    /// Level below which relative differences stop mattering in the tail fit, BSDF units:
    /// 1% of a white Lambertian, the same floor as the log metric of `fit::metrics`.
    pub tail_eps: f64,
}

impl Default for LobeOptions {
    fn default() -> Self {
        LobeOptions {
            max_peaks: 6,
            background_res: 32,
            merge_tolerance: 0.12,
            peak_contrast: 0.5,
            min_sigma_deg: 0.05,
            max_background: 160,
            max_sigma_deg: 12.0,
            tail_widths: 6,
            tail_eps: 0.01 / PI,
        }
    }
}

/// How well the lobes reproduce one incident direction's samples.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct FitQuality {
    /// Solid-angle weighted relative RMS of the DSF: sqrt(sum w (m - d)^2 / sum w d^2).
    pub rel_rms: f64,
    /// Solid-angle weighted RMS of ln((m + f) / (d + f)) over samples with d > 0, f the floor.
    pub log_rms: f64,
    /// The background lobes against what they represent (the cell means left after the
    /// peaks and the constant part), relative to the RMS of the set's own cell means: zero
    /// when the peaks and the constant part explain the data.
    pub background_rel_rms: f64,
    /// Measured hemispherical integral of the DSF (grid estimate).
    pub measured_integral: f64,
    /// Sum of the lobes' volumes.
    pub model_volume: f64,
}

/// The lobes of one incident direction in one component.
#[derive(Clone, Debug)]
pub struct LobeSet {
    pub incident: Dir,
    pub component: Component,
    pub lobes: Vec<Lobe>,
    /// Number of those lobes that came from peak fits (they come first in `lobes`).
    pub peaks: usize,
    pub error: FitQuality,
    /// BSDF floor: a quarter of RADIANCE's (the 1st percentile of values between 1e-8 and
    /// 1/pi). The lobes are smooth and need the floor only where nothing was measured; the
    /// full percentile sits at the diffuse level of a matte sample, where `max(model, floor)`
    /// would clip the lobes' ripples and bias hemispherical integrals upward.
    pub floor: f64,
    /// Constant (Lambertian) part of the BSDF, 1/sr: the level the measured values do not
    /// go below. It is held as a number, not as lobes, because a sum of Gaussian lobes is a
    /// poor constant: a Lambertian made of background blocks came back 9% low near the normal
    /// and up to 30% high toward the horizon. It is interpolated linearly between incident
    /// directions, with the same weights as the lobes' totals.
    pub diffuse: f64,
}

impl LobeSet {
    /// Sum of lobe volumes.
    pub fn volume(&self) -> f64 {
        self.lobes.iter().map(|l| l.volume()).sum()
    }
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

/// An orthonormal tangent basis at `d`.
fn tangent_basis(d: DVec3) -> (DVec3, DVec3) {
    let helper = if d.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let e1 = d.cross(helper).normalize();
    let e2 = d.cross(e1);
    (e1, e2)
}

/// Fits lobes to one incident set.
pub fn fit_lobes(set: &IncidentSet, opts: &LobeOptions) -> Result<LobeSet, WardError> {
    if set.samples.is_empty() {
        return Err(WardError::EmptySet {
            incident: set.incident.angles(),
        });
    }
    let detector_sign = set.component.detector().sign();
    let mut pts: Vec<DVec3> = Vec::with_capacity(set.samples.len());
    let mut vals: Vec<f64> = Vec::with_capacity(set.samples.len());
    for (index, s) in set.samples.iter().enumerate() {
        if !s.value.is_finite() {
            return Err(WardError::BadSample {
                incident: set.incident.angles(),
                index,
                why: format!("value {} is not finite", s.value),
            });
        }
        let w = s.outgoing.vec();
        if w.z * detector_sign < 0.0 {
            return Err(WardError::BadSample {
                incident: set.incident.angles(),
                index,
                why: format!(
                    "outgoing {} is not in the {} detector hemisphere",
                    s.outgoing.angles(),
                    set.component.detector().as_str()
                ),
            });
        }
        pts.push(w);
        vals.push(s.value * dsf_weight(w.z));
    }
    let floor = floor_of(set);

    // Background grid bookkeeping is needed for the solid-angle weights too.
    let n = opts.background_res.max(4);
    let cell_of = |w: DVec3| -> usize {
        let (sx, sy) = to_square(w);
        let ix = ((sx * n as f64) as usize).min(n - 1);
        let iy = ((sy * n as f64) as usize).min(n - 1);
        iy * n + ix
    };
    let cells: Vec<usize> = pts.par_iter().map(|&w| cell_of(w)).collect();
    let mut count = vec![0usize; n * n];
    for &c in &cells {
        count[c] += 1;
    }

    // 1. Peaks.
    let mut resid = vals.clone();
    let mut lobes: Vec<Lobe> = Vec::new();
    let min_r2 = opts.min_sigma_deg.to_radians().powi(2);
    let max_r2 = opts.max_sigma_deg.to_radians().powi(2);
    let mut first_amp = 0.0f64;
    for _ in 0..opts.max_peaks {
        let Some((k, &top)) = resid.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) else {
            break;
        };
        if top <= 0.0 {
            break;
        }
        let d0 = pts[k];
        // Surroundings: the 10th percentile of residuals within 20 degrees.
        let cos_r = 20f64.to_radians().cos();
        let mut near: Vec<f64> = pts
            .iter()
            .zip(&resid)
            .filter(|(w, _)| w.dot(d0) > cos_r)
            .map(|(_, &v)| v)
            .collect();
        if near.len() < 3 {
            break;
        }
        let p10 = near.len() / 10;
        near.select_nth_unstable_by(p10, |a, b| a.total_cmp(b));
        let b0 = near[p10].max(0.0);
        let amp = top - b0;
        let noise = local_noise(&pts, &resid, d0);
        if amp <= opts.peak_contrast * b0
            || amp <= 4.0 * noise
            || (first_amp > 0.0 && amp < 0.02 * first_amp)
        {
            break;
        }
        let Some((lobe, b, _rms)) = fit_peak(&pts, &resid, d0, top, b0, min_r2, max_r2) else {
            break;
        };
        // A fit that is not this candidate's peak (too broad, far away, or of another
        // height) ends the search: what remains is background.
        let sigma = lobe.r2.sqrt();
        if !(lobe.peak.is_finite() && lobe.peak > 0.3 * amp && lobe.peak < 3.0 * amp)
            || lobe.r2 >= 0.999 * max_r2
            || lobe.dir.vec().dot(d0).clamp(-1.0, 1.0).acos() > (2.0 * sigma).max(1f64.to_radians())
        {
            break;
        }
        if first_amp == 0.0 {
            first_amp = lobe.peak;
        }
        let found = elongate(&pts, &resid, &lobe, b, min_r2).unwrap_or_else(|| vec![lobe]);
        resid
            .par_iter_mut()
            .zip(pts.par_iter())
            .for_each(|(r, &w)| *r -= dsf(&found, w));
        lobes.extend(found);
    }
    if lobes.len() > 1 {
        joint_amplitudes(&pts, &vals, &mut lobes);
        resid.copy_from_slice(&vals);
        resid
            .par_iter_mut()
            .zip(pts.par_iter())
            .for_each(|(r, &w)| *r -= dsf(&lobes, w));
    }
    if opts.tail_widths > 0 && !lobes.is_empty() {
        fit_tails(&pts, &vals, &cells, &count, &mut lobes, opts);
        resid.copy_from_slice(&vals);
        resid
            .par_iter_mut()
            .zip(pts.par_iter())
            .for_each(|(r, &w)| *r -= dsf(&lobes, w));
    }
    let peaks = lobes.len();

    // 2. The constant part, then the background on the grid.
    let diffuse = diffuse_level(&pts, &resid, &cells, n * n);
    if diffuse > 0.0 {
        resid
            .par_iter_mut()
            .zip(pts.par_iter())
            .for_each(|(r, &w)| *r -= diffuse * dsf_weight(w.z));
    }
    let mut sum = vec![0.0f64; n * n];
    let mut sum2 = vec![0.0f64; n * n];
    for (&c, &r) in cells.iter().zip(&resid) {
        sum[c] += r;
        sum2[c] += r * r;
    }
    // Standard error of each cell mean: merging tolerates differences the noise explains.
    let se: Vec<f64> = (0..n * n)
        .map(|c| {
            let k = count[c] as f64;
            if count[c] > 1 {
                let m = sum[c] / k;
                ((sum2[c] / k - m * m).max(0.0) / (k - 1.0)).sqrt()
            } else {
                0.0
            }
        })
        .collect();
    let mut mean: Vec<Option<f64>> = (0..n * n)
        .map(|c| (count[c] > 0).then(|| sum[c] / count[c] as f64))
        .collect();
    inpaint(&mut mean, n, 2);
    let cell_omega = 2.0 * PI / (n * n) as f64;
    let measured_integral: f64 = {
        let mut vsum = vec![0.0f64; n * n];
        for (&c, &v) in cells.iter().zip(&vals) {
            vsum[c] += v;
        }
        let mut m2: Vec<Option<f64>> = (0..n * n)
            .map(|c| (count[c] > 0).then(|| vsum[c] / count[c] as f64))
            .collect();
        inpaint(&mut m2, n, 2);
        m2.into_iter()
            .flatten()
            .map(|v| v.max(0.0) * cell_omega)
            .sum()
    };
    // Means are not clamped: where the peak lobes overshoot, the negative residual cancels
    // positive neighbours in the same block instead of being thrown away (which would add
    // energy). A block whose net integral is negative gives no lobe.
    let bg: Vec<f64> = mean.iter().map(|m| m.unwrap_or(0.0)).collect();
    let known: Vec<bool> = mean.iter().map(|m| m.is_some()).collect();
    let zsign = detector_sign;
    let mut tol = opts.merge_tolerance;
    let under: Vec<f64> = (0..n * n)
        .map(|c| {
            let w = from_square(
                ((c % n) as f64 + 0.5) / n as f64,
                ((c / n) as f64 + 0.5) / n as f64,
                zsign,
            );
            diffuse * dsf_weight(w.z)
        })
        .collect();
    let mut leaves = quadtree_leaves(&bg, &se, &known, &under, n, tol);
    while leaves.len() > opts.max_background.max(1) && tol < 100.0 {
        tol *= 1.5;
        leaves = quadtree_leaves(&bg, &se, &known, &under, n, tol);
    }
    let mut background: Vec<Lobe> = Vec::with_capacity(leaves.len());
    for (x0, y0, size) in leaves {
        let mut vol = 0.0;
        let mut centroid = DVec3::ZERO;
        for iy in y0..y0 + size {
            for ix in x0..x0 + size {
                let v = bg[iy * n + ix];
                vol += v * cell_omega;
                if v > 0.0 {
                    let w = from_square(
                        (ix as f64 + 0.5) / n as f64,
                        (iy as f64 + 0.5) / n as f64,
                        zsign,
                    );
                    centroid += v * w;
                }
            }
        }
        // Rounding residue (what is left of a set the constant part explains) is no lobe.
        if vol <= 1e-9 * measured_integral {
            continue;
        }
        let Some(dir) = Dir::new(centroid) else {
            continue;
        };
        let width = (cell_omega * (size * size) as f64).sqrt();
        // Lobe sigma as a fraction of the block's width. Equal lobes one width apart ripple by
        // about 2 exp(-2 pi^2 f^2) per dimension: 1e-4 at f = 0.7 (the old value), 0.5% at
        // 0.55, 4% at 0.45; a narrower lobe blurs less across blocks of different sizes.
        // Measured (log_rms at measured / unmeasured incidences, TT -g 6): frosted glass
        // 0.089 / 0.075 at 0.7, 0.080 / 0.067 at 0.55; the aniso case 0.069 / 0.079 and
        // 0.058 / 0.079; the film unchanged.
        let r2 = (BACKGROUND_SIGMA * width).powi(2);
        background.push(Lobe::from_volume(dir, r2, vol));
    }
    let targets = background_targets(&bg, &mean, &cells, &pts, n, zsign);
    refit_background(&mut background, &targets);
    let background_rel_rms = background_error(&background, &targets, &cells, &vals);
    lobes.extend(background);

    // 3. Per-incident error, with solid-angle weights 1 / (samples in the cell).
    // Through the bucketed field the interpolated sets use (the broad lobes tabulated, ~1e-3
    // of their sum): the error report needs no more, and a plain sum over every lobe at
    // every sample was a sixth of the fit.
    let field = LobeField::with_diffuse(lobes, diffuse);
    let (rel_rms, log_rms) = weighted_error(&pts, &vals, &cells, &count, floor, |w| field.dsf(w));
    let lobes = field.lobes;
    let error = FitQuality {
        rel_rms,
        log_rms,
        background_rel_rms,
        measured_integral,
        model_volume: lobes.iter().map(|l| l.volume()).sum(),
    };
    Ok(LobeSet {
        incident: set.incident,
        component: set.component,
        lobes,
        peaks,
        error,
        floor,
        diffuse,
    })
}

/// Relative and log RMS of a model DSF against a set's values `vals` at `pts`, each sample
/// weighted by the solid angle it stands for (1 / the samples in its grid cell):
/// `sqrt(sum w (m - d)^2 / sum w d^2)` and the RMS of `ln((m + f) / (d + f))` over samples
/// with `d > 0`, `f` the floor as a DSF.
fn weighted_error(
    pts: &[DVec3],
    vals: &[f64],
    cells: &[usize],
    count: &[usize],
    floor: f64,
    model: impl Fn(DVec3) -> f64 + Sync,
) -> (f64, f64) {
    let model: Vec<f64> = pts.par_iter().map(|&w| model(w)).collect();
    let (mut num, mut den, mut lsum, mut lw) = (0.0, 0.0, 0.0, 0.0);
    for i in 0..pts.len() {
        let w = 1.0 / count[cells[i]].max(1) as f64;
        let (m, d) = (model[i], vals[i]);
        num += w * (m - d).powi(2);
        den += w * d * d;
        if d > 0.0 {
            let f = floor * dsf_weight(pts[i].z);
            lsum += w * ((m + f) / (d + f)).ln().powi(2);
            lw += w;
        }
    }
    (
        if den > 0.0 { (num / den).sqrt() } else { 0.0 },
        if lw > 0.0 { (lsum / lw).sqrt() } else { 0.0 },
    )
}

/// A set's samples prepared as the lobe fit sees them: directions, DSF values, grid cells
/// and samples per cell.
pub(crate) struct Prepared {
    pts: Vec<DVec3>,
    vals: Vec<f64>,
    cells: Vec<usize>,
    count: Vec<usize>,
    floor: f64,
}

impl Prepared {
    /// `set` on a `background_res` grid; samples on the wrong side or not finite are left
    /// out (the fit refuses them; this only scores).
    pub(crate) fn new(set: &IncidentSet, background_res: usize) -> Prepared {
        let detector_sign = set.component.detector().sign();
        let n = background_res.max(4);
        let mut pts = Vec::with_capacity(set.samples.len());
        let mut vals = Vec::with_capacity(set.samples.len());
        let mut cells = Vec::with_capacity(set.samples.len());
        let mut count = vec![0usize; n * n];
        for s in &set.samples {
            let w = s.outgoing.vec();
            if !s.value.is_finite() || w.z * detector_sign < 0.0 {
                continue;
            }
            let (sx, sy) = to_square(w);
            let ix = ((sx * n as f64) as usize).min(n - 1);
            let iy = ((sy * n as f64) as usize).min(n - 1);
            pts.push(w);
            vals.push(s.value * dsf_weight(w.z));
            cells.push(iy * n + ix);
            count[iy * n + ix] += 1;
        }
        Prepared {
            pts,
            vals,
            cells,
            count,
            floor: floor_of(set),
        }
    }

    /// Relative and log RMS of `field` against these samples (as [`FitQuality`]'s).
    pub(crate) fn error(&self, field: &LobeField) -> (f64, f64) {
        weighted_error(
            &self.pts,
            &self.vals,
            &self.cells,
            &self.count,
            self.floor,
            |w| field.dsf(w),
        )
    }
}

/// RMS misfit of the background lobes at their targets, relative to the RMS of the set's
/// cell means (see [`FitQuality::background_rel_rms`]).
fn background_error(
    background: &[Lobe],
    targets: &[(DVec3, f64, f64)],
    cells: &[usize],
    vals: &[f64],
) -> f64 {
    let ncell = cells.iter().copied().max().map_or(0, |c| c + 1);
    let mut sum = vec![0.0f64; ncell];
    let mut count = vec![0usize; ncell];
    for (&c, &v) in cells.iter().zip(vals) {
        sum[c] += v;
        count[c] += 1;
    }
    let scale2: f64 = sum
        .iter()
        .zip(&count)
        .filter(|(_, &k)| k > 0)
        .map(|(s, &k)| (s / k as f64).powi(2))
        .sum::<f64>();
    let misfit2: f64 = targets
        .iter()
        .filter(|t| t.2 >= 1.0)
        .map(|&(w, y, _)| (dsf(background, w) - y).powi(2))
        .sum();
    if scale2 > 0.0 {
        (misfit2 / scale2).sqrt()
    } else {
        0.0
    }
}

/// Share of the grid cells (lowest first) whose mean sets the constant level.
const DIFFUSE_PERCENTILE: f64 = 0.02;

/// Outgoing theta beyond which cells do not take part in the constant level: grazing
/// values carry the most noise once divided by the cosine.
const DIFFUSE_MAX_THETA_DEG: f64 = 80.0;

/// The constant BSDF level below what remains after the peaks (`resid`, DSF): the
/// [`DIFFUSE_PERCENTILE`] point of the grid cells' mean BSDF, over cells with at least
/// three samples within [`DIFFUSE_MAX_THETA_DEG`]. Cell means average the noise, so the
/// level is not pulled down by single negative samples; zero when the cells' low end is at
/// or below zero.
fn diffuse_level(pts: &[DVec3], resid: &[f64], cells: &[usize], ncells: usize) -> f64 {
    let zmin = DIFFUSE_MAX_THETA_DEG.to_radians().cos();
    let mut sum = vec![0.0f64; ncells];
    let mut count = vec![0usize; ncells];
    for ((w, &r), &c) in pts.iter().zip(resid).zip(cells) {
        if w.z.abs() >= zmin {
            sum[c] += r / dsf_weight(w.z);
            count[c] += 1;
        }
    }
    let mut means: Vec<f64> = sum
        .iter()
        .zip(&count)
        .filter(|(_, &k)| k >= 3)
        .map(|(s, &k)| s / k as f64)
        .collect();
    if means.len() < 8 {
        return 0.0;
    }
    let k = ((means.len() as f64 * DIFFUSE_PERCENTILE) as usize).min(means.len() - 1);
    means.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    let level = means[k];
    if level.is_finite() && level > 0.0 {
        level
    } else {
        0.0
    }
}

/// Where and how much the background lobes must match: one target per grid cell with a
/// value, at the mean direction of the cell's samples (the point whose value the cell mean
/// estimates; pgII rings cross a cell off its centre), or at the cell centre for a cell
/// filled from its neighbours, which counts a quarter as much.
fn background_targets(
    bg: &[f64],
    mean: &[Option<f64>],
    cells: &[usize],
    pts: &[DVec3],
    n: usize,
    zsign: f64,
) -> Vec<(DVec3, f64, f64)> {
    let mut centroid = vec![DVec3::ZERO; n * n];
    for (&c, &w) in cells.iter().zip(pts) {
        centroid[c] += w;
    }
    (0..n * n)
        .filter(|&c| mean[c].is_some())
        .map(|c| match centroid[c].try_normalize() {
            Some(w) => (w, bg[c], 1.0),
            None => {
                let (ix, iy) = (c % n, c / n);
                let w = from_square(
                    (ix as f64 + 0.5) / n as f64,
                    (iy as f64 + 0.5) / n as f64,
                    zsign,
                );
                (w, bg[c], 0.25)
            }
        })
        .collect()
}

/// Refits the background lobes' heights by non-negative least squares so that their sum
/// matches the residual's cell means (`targets`: direction, value, weight; every cell has
/// the same solid angle).
///
/// Each block's lobe starts with exactly the block's integral, but a sum of Gaussians with
/// those heights is a blurred copy of the background, not the background: where blocks of
/// different sizes meet, near the horizon (where half of a lobe's mass is cut off and the
/// rest is raised to keep its volume), and on a sloped plateau. A pure Lambertian came back
/// 9% low near the normal and up to 30% high toward the horizon. Matching the values
/// (RADIANCE's `make_rbfrep` iterates toward the same end) removes that bias; the
/// integral then follows from the values. The moment-matched heights stay when the
/// system cannot be solved.
fn refit_background(lobes: &mut Vec<Lobe>, targets: &[(DVec3, f64, f64)]) {
    let k = lobes.len();
    if k == 0 || targets.len() < k {
        return;
    }
    let mut g = nalgebra::DMatrix::<f64>::zeros(k, k);
    let mut b = nalgebra::DVector::<f64>::zeros(k);
    let mut row = vec![0.0f64; k];
    for &(w, y, wt) in targets {
        for (j, l) in lobes.iter().enumerate() {
            let e = (l.dir.vec().dot(w) - 1.0) / l.r2;
            row[j] = if e > -40.0 { fast_exp(e.min(0.0)) } else { 0.0 };
        }
        for i in 0..k {
            if row[i] == 0.0 {
                continue;
            }
            b[i] += wt * row[i] * y;
            for j in i..k {
                g[(i, j)] += wt * row[i] * row[j];
            }
        }
    }
    for i in 0..k {
        for j in 0..i {
            g[(i, j)] = g[(j, i)];
        }
    }
    // A light pull toward the moment-matched heights keeps neighbouring lobes from trading
    // height where the targets cannot tell them apart (as many lobes as cells).
    for i in 0..k {
        let pull = BACKGROUND_RIDGE * g[(i, i)];
        g[(i, i)] += pull;
        b[i] += pull * lobes[i].peak;
    }
    let Some(x) = nnls_gram(&g, &b) else {
        return;
    };
    if x.iter().any(|v| !v.is_finite()) {
        return;
    }
    for (l, &h) in lobes.iter_mut().zip(&x) {
        l.peak = h;
    }
    lobes.retain(|l| l.peak > 0.0);
}

/// An elongated peak as a chain of isotropic lobes, when that fits clearly better than the
/// one isotropic lobe `lobe` (over background `b`) found for it.
///
/// The isotropic fit of an elliptical peak settles between its two widths: the FWHM comes out
/// ~35% too wide across a 2:1 peak and too narrow along it. The ellipse is measured by a
/// weighted log-quadratic fit of the samples above a tenth of the peak (gnomonic coordinates
/// about the centre); an elliptical Gaussian with widths `sa > sb` is exactly an isotropic
/// Gaussian of width `sb` convolved with a 1-D Gaussian of width `sqrt(sa^2 - sb^2)` along the
/// long axis, so the chain is lobes of width `sb` every `0.6 sb` along that axis, weighted
/// by that 1-D Gaussian, with one common height by least squares. Every lobe stays
/// isotropic, so transport and interpolation are unchanged. The chain replaces the lobe only
/// where the axis ratio is at least [`ELONGATED_RATIO`] and it cuts the squared error near
/// the peak to below [`ELONGATED_GAIN`] of the single lobe's.
fn elongate(pts: &[DVec3], resid: &[f64], lobe: &Lobe, b: f64, min_r2: f64) -> Option<Vec<Lobe>> {
    let c = lobe.dir.vec();
    let (e1, e2) = tangent_basis(c);
    let sigma = lobe.r2.sqrt();
    let cos_fit = (3.0 * sigma).min(0.6).cos();
    let mut ata = nalgebra::Matrix6::<f64>::zeros();
    let mut atb = nalgebra::Vector6::<f64>::zeros();
    let mut used = 0usize;
    for (w, &r) in pts.iter().zip(resid) {
        let cw = w.dot(c);
        let y = r - b;
        if cw < cos_fit || y <= 0.1 * lobe.peak {
            continue;
        }
        let (u, v) = (w.dot(e1) / cw, w.dot(e2) / cw);
        let row = nalgebra::Vector6::new(1.0, u, v, u * u, v * v, u * v);
        let wt = (y / lobe.peak).powi(2);
        ata += wt * row * row.transpose();
        atb += wt * y.ln() * row;
        used += 1;
    }
    if used < 24 {
        return None;
    }
    let q = ata.lu().solve(&atb)?;
    // ln y = ... - 1/2 x^T A x with A = -[[2 q3, q5], [q5, 2 q4]].
    let a = nalgebra::Matrix2::new(-2.0 * q[3], -q[5], -q[5], -2.0 * q[4]);
    let eig = a.symmetric_eigen();
    let (k_long, k_short) = if eig.eigenvalues[0] <= eig.eigenvalues[1] {
        (0, 1)
    } else {
        (1, 0)
    };
    let (l_long, l_short) = (eig.eigenvalues[k_long], eig.eigenvalues[k_short]);
    if !(l_long > 0.0 && l_short > 0.0 && l_long.is_finite() && l_short.is_finite()) {
        return None;
    }
    let (sa, sb) = (
        1.0 / l_long.sqrt(),
        (1.0 / l_short.sqrt()).max(min_r2.sqrt()),
    );
    if !(sa >= ELONGATED_RATIO * sb && sa < 0.6) {
        return None;
    }
    let ax = eig.eigenvectors.column(k_long);
    let m = (ax[0] * e1 + ax[1] * e2).normalize();
    let st = (sa * sa - sb * sb).sqrt();
    let step = 0.6 * sb;
    let k = (3.0 * st / step).ceil() as i64;
    // Centre first, then outward (0, 1, -1, 2, -2, ...): the first lobe of a set's first
    // peak is its main one, around which `fit_tails` builds the tail ladder.
    let shapes: Vec<(DVec3, f64)> = std::iter::once(0)
        .chain((1..=k).flat_map(|j| [j, -j]))
        .filter_map(|j| {
            let t = j as f64 * step;
            let g = (-(t * t) / (2.0 * st * st)).exp();
            let d = (c * t.cos() + m * t.sin()).normalize();
            // Only centres on the peak's side of the horizon (as the tail ladder's rungs).
            (g > 1e-3 && d.z * c.z.signum() > 0.0).then_some((d, g))
        })
        .collect();
    let r2 = sb * sb;
    let chain_at = |w: DVec3| -> f64 {
        shapes
            .iter()
            .map(|&(d, g)| {
                let e = (d.dot(w) - 1.0) / r2;
                if e > -40.0 {
                    g * fast_exp(e)
                } else {
                    0.0
                }
            })
            .sum()
    };
    // Height and comparison over the samples within 3 long-axis widths.
    let cos_cmp = (3.0 * sa).min(0.8).cos();
    let near: Vec<usize> = (0..pts.len())
        .filter(|&i| pts[i].dot(c) > cos_cmp)
        .collect();
    let (mut num, mut den) = (0.0, 0.0);
    for &i in &near {
        let s = chain_at(pts[i]);
        num += s * (resid[i] - b);
        den += s * s;
    }
    if !(den > 0.0 && num > 0.0) {
        return None;
    }
    let h = num / den;
    let (mut sse_chain, mut sse_one) = (0.0, 0.0);
    for &i in &near {
        let y = resid[i] - b;
        sse_chain += (h * chain_at(pts[i]) - y).powi(2);
        sse_one += (lobe.value(pts[i]) - y).powi(2);
    }
    // False for NaN as well.
    let better = sse_chain < ELONGATED_GAIN * sse_one;
    if !better {
        return None;
    }
    let chain: Vec<Lobe> = shapes
        .iter()
        .filter_map(|&(d, g)| {
            Dir::new(d).map(|dir| Lobe {
                dir,
                r2,
                peak: h * g,
            })
        })
        .collect();
    (!chain.is_empty()).then_some(chain)
}

/// Weight of the pull toward the moment-matched heights in [`refit_background`], relative
/// to each lobe's own term of the normal equations.
const BACKGROUND_RIDGE: f64 = 0.05;

/// Background lobe sigma as a fraction of its quadtree block's width (see `fit_lobes`).
const BACKGROUND_SIGMA: f64 = 0.55;

/// Axis ratio from which a peak is tried as a chain ([`elongate`]).
const ELONGATED_RATIO: f64 = 1.25;
/// Squared-error ratio below which the chain replaces the single lobe.
const ELONGATED_GAIN: f64 = 0.5;

/// Refits the heights of overlapping peak lobes together. Each was fitted to what the
/// previous ones left, so where they overlap their sum overshoots; a joint non-negative least
/// squares over the samples near any peak, with a plane for the local background, fixes the
/// heights while keeping the fitted centres and widths.
fn joint_amplitudes(pts: &[DVec3], vals: &[f64], lobes: &mut Vec<Lobe>) {
    let k = lobes.len();
    let d0 = lobes[0].dir.vec();
    let (e1, e2) = tangent_basis(d0);
    let zones: Vec<(DVec3, f64)> = lobes
        .iter()
        .map(|l| (l.dir.vec(), (2.5 * l.r2.sqrt()).min(0.6).cos()))
        .collect();
    let dim = k + 3;
    // The normal equations of every lobe at once; an inactive lobe's row and column are
    // blanked in a copy (what leaving it out of each sample's row gives), so the samples are
    // summed once rather than once per active-set step.
    let mut full = nalgebra::DMatrix::<f64>::zeros(dim, dim);
    let mut full_b = nalgebra::DVector::<f64>::zeros(dim);
    let mut row = nalgebra::DVector::<f64>::zeros(dim);
    let mut used = 0usize;
    for (w, &y) in pts.iter().zip(vals) {
        if !zones.iter().any(|(c, cz)| w.dot(*c) > *cz) {
            continue;
        }
        for (j, l) in lobes.iter().enumerate() {
            row[j] = l.value(*w) / l.peak;
        }
        row[k] = 1.0;
        row[k + 1] = w.dot(e1);
        row[k + 2] = w.dot(e2);
        full.ger(1.0, &row, &row, 1.0);
        full_b.axpy(y, &row, 1.0);
        used += 1;
    }
    if used < dim * 4 {
        return;
    }
    let mut active: Vec<bool> = vec![true; k];
    for _ in 0..k {
        let mut ata = full.clone();
        let mut atb = full_b.clone();
        for j in 0..k {
            if !active[j] {
                ata.row_mut(j).fill(0.0);
                ata.column_mut(j).fill(0.0);
                ata[(j, j)] = 1.0;
                atb[j] = 0.0;
            }
        }
        let Some(x) = ata.clone().lu().solve(&atb) else {
            return;
        };
        let mut worst = None;
        for j in 0..k {
            if active[j] && x[j] <= 0.0 && worst.is_none_or(|w: usize| x[j] < x[w]) {
                worst = Some(j);
            }
        }
        match worst {
            Some(j) => active[j] = false,
            None => {
                for j in 0..k {
                    if active[j] && x[j].is_finite() {
                        lobes[j].peak = x[j];
                    }
                }
                let mut j = 0;
                lobes.retain(|_| {
                    let keep = active[j];
                    j += 1;
                    keep
                });
                return;
            }
        }
    }
}

/// Growth of sigma from one tail rung to the next.
pub const TAIL_RATIO: f64 = 1.5;

/// Tail lobes are kept only when they bring the fit's objective to at most this fraction
/// of what the peaks alone reach.
const TAIL_MIN_GAIN: f64 = 0.5;

/// Broadest tail lobe, degrees: beyond it the background grid resolves the shape.
const TAIL_MAX_SIGMA_DEG: f64 = 40.0;

/// Adds tail lobes around the strongest peak and refits every peak lobe's height with them.
///
/// The greedy peak search fits each lobe in absolute least squares near its centre, so it
/// follows the core of a peak and leaves the tail (which for a GGX lobe carries a large share
/// of the energy at values 10-1000x below the peak) to the background grid, whose merged
/// blocks turn it into a few wide blobs: 2-6x off over tens of degrees. Here a dictionary of
/// isotropic lobes is built around the main peak, rung `k` having sigma
/// `sigma_0 * TAIL_RATIO^k`, centred on the peak, displaced by half and one sigma both ways
/// along the radial direction (refraction and off-specular tails are skewed that way) and by
/// half a sigma both ways across it (a lobe squeezed toward the horizon is wider in azimuth), and all
/// heights (the peaks' and the dictionary's) are found together by non-negative least squares
/// on every sample with weights `omega / (max(y, 0) + eps |cos|)^2`: relative error, the
/// linearisation of a log error with floor `eps`. NNLS leaves most of the dictionary at zero;
/// those lobes are dropped. Every lobe stays a plain isotropic Gaussian, so transport and
/// interpolation are unchanged.
fn fit_tails(
    pts: &[DVec3],
    vals: &[f64],
    cells: &[usize],
    count: &[usize],
    lobes: &mut Vec<Lobe>,
    opts: &LobeOptions,
) {
    let main = lobes[0];
    let c = main.dir.vec();
    // Radial direction: away from the detector normal (any if the peak is at the normal).
    let radial = {
        let t = DVec3::new(c.x, c.y, 0.0);
        if t.length() > 1e-6 {
            (t - t.dot(c) * c).normalize()
        } else {
            tangent_basis(c).0
        }
    };
    let mut shapes: Vec<(DVec3, f64)> = lobes.iter().map(|l| (l.dir.vec(), l.r2)).collect();
    let npeaks = shapes.len();
    let s0 = main.r2.sqrt();
    let smax = TAIL_MAX_SIGMA_DEG.to_radians();
    // Two narrower rungs too: a microfacet peak is cuspier than a Gaussian, and without them
    // a relative fit lowers the apex to spread the error over the shoulders.
    let smin = opts.min_sigma_deg.to_radians();
    for k in -2..=opts.tail_widths as i32 {
        let sk = s0 * TAIL_RATIO.powi(k);
        if k == 0 || sk < smin {
            continue;
        }
        if sk > smax {
            break;
        }
        let perp = c.cross(radial);
        for (off, e) in [
            (0.0, radial),
            (0.5, radial),
            (-0.5, radial),
            (1.0, radial),
            (-1.0, radial),
            (0.5, perp),
            (-0.5, perp),
        ] {
            let a = off * sk;
            let d = (c * a.cos() + e * a.sin()).normalize();
            // A centre beyond the horizon would need the other branch of the hemisphere
            // fraction (it is tabulated for centres above it): leave such rungs out.
            if d.z * c.z.signum() > 0.0 {
                shapes.push((d, sk * sk));
            }
        }
    }
    if shapes.len() == npeaks {
        return;
    }
    // One more column, a Lambertian DSF (`|cos|`): a diffuse part is fitted with it and not
    // with the broad rungs, and then left to the background grid as before (lobes that sit
    // on the peak would carry diffuse energy along with the peak across incidences).
    let m = shapes.len() + 1;
    let eps = opts.tail_eps;
    // The objective is the sum of two normalised mean squares: relative error (what the log
    // metric sees, the tail) and error relative to the set's RMS value (what the relative RMS
    // sees, the peak). Relative error alone trades the apex for the shoulders where the
    // isotropic lobes cannot follow a lobe squeezed toward the horizon.
    let (sw, swy2) = vals
        .iter()
        .zip(cells)
        .fold((0.0, 0.0), |(a, b), (&y, &cell)| {
            let om = 1.0 / count[cell].max(1) as f64;
            (a + om, b + om * y * y)
        });
    if !(sw > 0.0 && swy2 > 0.0) {
        return;
    }
    let abs_w = sw / swy2;
    // The normal equations G = A^T W A, b = A^T W y, c = y^T W y, accumulated with one matrix
    // product per block of samples (a rank-1 update per sample was most of the lobe fit's time
    // on ~80,000-point sets with ~80 columns). Fixed spans of samples are summed in parallel
    // and their results added in order, so the fit is bit-identical whatever the thread count
    // or scheduling (a rayon fold/reduce splits where work-stealing happens to).
    const BLOCK: usize = 256;
    const SPAN: usize = 16 * BLOCK;
    let columns: Vec<(DVec3, f64)> = shapes.iter().map(|&(d, r2)| (d, 1.0 / r2)).collect();
    let span_sums: Vec<_> = pts
        .par_chunks(SPAN)
        .enumerate()
        .map(|(si, span)| {
            let mut g = nalgebra::DMatrix::<f64>::zeros(m, m);
            let mut b = nalgebra::DVector::<f64>::zeros(m);
            let mut c = 0.0;
            let mut a = nalgebra::DMatrix::<f64>::zeros(BLOCK, m);
            let mut ys = nalgebra::DVector::<f64>::zeros(BLOCK);
            for (bi, chunk) in span.chunks(BLOCK).enumerate() {
                // Rows scaled by sqrt(weight), so A^T A carries the weights; rows past the
                // end of a short last block stay zero.
                a.fill(0.0);
                ys.fill(0.0);
                for (r, &w) in chunk.iter().enumerate() {
                    let k = si * SPAN + bi * BLOCK + r;
                    let (y, cell) = (vals[k], cells[k]);
                    let scale = y.max(0.0) + eps * dsf_weight(w.z);
                    let wt = (1.0 / (scale * scale) + abs_w) / count[cell].max(1) as f64;
                    let sq = wt.sqrt();
                    for (j, (d, inv_r2)) in columns.iter().enumerate() {
                        let e = (d.dot(w) - 1.0) * inv_r2;
                        a[(r, j)] = if e > -40.0 { sq * fast_exp(e) } else { 0.0 };
                    }
                    a[(r, m - 1)] = sq * dsf_weight(w.z);
                    ys[r] = sq * y;
                    c += wt * y * y;
                }
                // A^T as its own matrix: nalgebra hands `gemm` to matrixmultiply's blocked
                // kernel, where `gemm_tr` takes one column dot product per entry.
                let at = a.transpose();
                g.gemm(1.0, &at, &a, 1.0);
                b.gemv_tr(1.0, &a, &ys, 1.0);
            }
            (g, b, c)
        })
        .collect();
    let mut g = nalgebra::DMatrix::<f64>::zeros(m, m);
    let mut b = nalgebra::DVector::<f64>::zeros(m);
    let mut c = 0.0;
    for (gs, bs, cs) in &span_sums {
        g += gs;
        b += bs;
        c += cs;
    }
    let Some(x) = nnls_gram(&g, &b) else {
        return;
    };
    if !x[..m - 1].iter().any(|&v| v > 0.0) {
        return;
    }
    // The same objective with the peaks' heights (and the diffuse column) alone: a peak that
    // is Gaussian to begin with (a redirecting film's beam) gains little from tail lobes,
    // which would only add lobes to transport and to every tree cell. Keep the tails only
    // where they cut the objective by a clear factor.
    let objective = |x: &[f64]| -> f64 {
        let xv = nalgebra::DVector::<f64>::from_column_slice(x);
        c - 2.0 * b.dot(&xv) + xv.dot(&(&g * &xv))
    };
    let base: Vec<usize> = (0..npeaks).chain(std::iter::once(m - 1)).collect();
    let sub_g = g.select_rows(base.iter()).select_columns(base.iter());
    let sub_b = b.select_rows(base.iter());
    let mut x_base = vec![0.0; m];
    if let Some(xb) = nnls_gram(&sub_g, &sub_b) {
        for (k, &j) in base.iter().enumerate() {
            x_base[j] = xb[k];
        }
    }
    let (j_full, j_base) = (objective(&x), objective(&x_base));
    if j_full.is_nan() || j_full > TAIL_MIN_GAIN * j_base {
        return;
    }
    let mut out = Vec::with_capacity(m);
    for (j, &(d, r2)) in shapes.iter().enumerate().take(m - 1) {
        if x[j] > 0.0 && x[j].is_finite() {
            if let Some(dir) = Dir::new(d) {
                out.push(Lobe {
                    dir,
                    r2,
                    peak: x[j],
                });
            }
        }
    }
    *lobes = out;
}

/// Non-negative least squares `min |A x - y|^2, x >= 0` from the normal equations
/// `G = A^T A`, `b = A^T y` (Lawson and Hanson's active-set method). `None` when a subproblem
/// cannot be solved.
fn nnls_gram(g: &nalgebra::DMatrix<f64>, b: &nalgebra::DVector<f64>) -> Option<Vec<f64>> {
    let m = b.len();
    let mut x = vec![0.0; m];
    let mut passive = vec![false; m];
    let scale = (0..m).map(|i| g[(i, i)]).fold(0.0, f64::max).max(1e-300);
    let tol = 1e-12 * b.iter().map(|v| v.abs()).fold(0.0, f64::max);
    let solve = |set: &[usize]| -> Option<Vec<f64>> {
        let k = set.len();
        let mut a = nalgebra::DMatrix::<f64>::zeros(k, k);
        let mut r = nalgebra::DVector::<f64>::zeros(k);
        for (p, &i) in set.iter().enumerate() {
            r[p] = b[i];
            for (q, &j) in set.iter().enumerate() {
                a[(p, q)] = g[(i, j)];
            }
            // A tiny ridge: dictionary columns can be nearly collinear.
            a[(p, p)] += 1e-11 * scale;
        }
        let z = a.cholesky()?.solve(&r);
        Some(z.iter().copied().collect())
    };
    for _ in 0..3 * m {
        // Gradient of the objective's negative: b - G x.
        let w: Vec<f64> = (0..m)
            .map(|i| b[i] - (0..m).map(|j| g[(i, j)] * x[j]).sum::<f64>())
            .collect();
        let Some(j) = (0..m)
            .filter(|&i| !passive[i] && w[i] > tol)
            .max_by(|&p, &q| w[p].total_cmp(&w[q]))
        else {
            break;
        };
        passive[j] = true;
        for _ in 0..3 * m {
            let set: Vec<usize> = (0..m).filter(|&i| passive[i]).collect();
            let z = solve(&set)?;
            if z.iter().all(|&v| v > 0.0) {
                for (p, &i) in set.iter().enumerate() {
                    x[i] = z[p];
                }
                break;
            }
            let mut alpha = 1.0f64;
            for (p, &i) in set.iter().enumerate() {
                if z[p] <= 0.0 {
                    let d = x[i] - z[p];
                    if d > 0.0 {
                        alpha = alpha.min(x[i] / d);
                    }
                }
            }
            for (p, &i) in set.iter().enumerate() {
                x[i] += alpha * (z[p] - x[i]);
                if x[i] <= 1e-14 * (1.0 + z[p].abs()) {
                    x[i] = 0.0;
                    passive[i] = false;
                }
            }
            if !passive.iter().any(|&p| p) {
                break;
            }
        }
    }
    Some(x)
}

/// Noise level of the residual near `d0`, from differences of consecutive samples (in file
/// order) that are neighbours on the sphere (within 0.5 degrees), within 5 degrees of `d0`:
/// 1.4826 * median |difference| / sqrt 2. Path-ordered files (every pgII export) give many
/// such pairs; the signal changes little over 0.5 degrees, so this measures the noise and not
/// the misfit of the lobes found so far. Zero when there are too few pairs.
fn local_noise(pts: &[DVec3], resid: &[f64], d0: DVec3) -> f64 {
    let cos_near = 0.5f64.to_radians().cos();
    let cos_zone = 5f64.to_radians().cos();
    let mut diffs: Vec<f64> = pts
        .windows(2)
        .zip(resid.windows(2))
        .filter(|(w, _)| w[0].dot(d0) > cos_zone && w[0].dot(w[1]) > cos_near)
        .map(|(_, r)| (r[1] - r[0]).abs())
        .collect();
    if diffs.len() < 10 {
        return 0.0;
    }
    let k = diffs.len() / 2;
    diffs.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    1.4826 * diffs[k] / std::f64::consts::SQRT_2
}

/// RADIANCE's floor: the 1st percentile of BSDF values between 1e-8 and 1/pi.
fn floor_of(set: &IncidentSet) -> f64 {
    let mut v: Vec<f64> = set
        .samples
        .iter()
        .map(|s| s.value)
        .filter(|&x| x > 1e-8 && x < 1.0 / PI)
        .collect();
    if v.is_empty() {
        return 0.0;
    }
    let k = v.len() / 100;
    v.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    0.25 * v[k]
}

/// Fills empty cells from the mean of their known 8-neighbours, `passes` times.
fn inpaint(mean: &mut [Option<f64>], n: usize, passes: usize) {
    for _ in 0..passes {
        let snapshot = mean.to_vec();
        for iy in 0..n {
            for ix in 0..n {
                if snapshot[iy * n + ix].is_some() {
                    continue;
                }
                let (mut s, mut c) = (0.0, 0);
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let (x, y) = (ix as i64 + dx, iy as i64 + dy);
                        if x < 0 || y < 0 || x >= n as i64 || y >= n as i64 {
                            continue;
                        }
                        if let Some(v) = snapshot[y as usize * n + x as usize] {
                            s += v;
                            c += 1;
                        }
                    }
                }
                if c >= 2 {
                    mean[iy * n + ix] = Some(s / c as f64);
                }
            }
        }
    }
}

/// Leaves `(x0, y0, size)` of a quadtree over the `n x n` grid: 2x2 blocks of equal-size leaves
/// merge while their values agree within `tol` of their mean plus three standard errors (so
/// noise alone does not keep blocks apart) plus a small absolute allowance (so near-zero
/// regions merge), up to 8x8 cells. `base` is what lies under `v` in each cell (the constant
/// part, as a DSF): `tol` is relative to the whole value, `v + base`, because that is what
/// the model's relative error is measured against; a small sheen on a bright diffuse body
/// needs no more blocks than the sheen alone on a dark one.
fn quadtree_leaves(
    v: &[f64],
    se: &[f64],
    known: &[bool],
    base: &[f64],
    n: usize,
    tol: f64,
) -> Vec<(usize, usize, usize)> {
    let vmax = v.iter().cloned().fold(0.0, f64::max);
    let abs_tol = 1e-3 * vmax;
    // Level 0: each cell is a leaf with its own value and standard error.
    let mut size = 1;
    let mut level: Vec<Option<(f64, f64, bool, f64)>> = (0..n * n)
        .map(|c| Some((v[c], se[c], known[c], base[c])))
        .collect();
    let mut leaves = Vec::new();
    let mut side = n;
    while side > 1 && size < 8 {
        let half = side / 2;
        let mut next = vec![None; half * half];
        for by in 0..half {
            for bx in 0..half {
                let kids = [
                    level[(2 * by) * side + 2 * bx],
                    level[(2 * by) * side + 2 * bx + 1],
                    level[(2 * by + 1) * side + 2 * bx],
                    level[(2 * by + 1) * side + 2 * bx + 1],
                ];
                let merged = if kids.iter().all(|k| matches!(k, Some((_, _, true, _)))) {
                    let vs: Vec<(f64, f64)> = kids.iter().flatten().map(|k| (k.0, k.1)).collect();
                    let under = kids.iter().flatten().map(|k| k.3).sum::<f64>() / 4.0;
                    let mx = vs.iter().map(|x| x.0).fold(f64::MIN, f64::max);
                    let mn = vs.iter().map(|x| x.0).fold(f64::MAX, f64::min);
                    let mean = vs.iter().map(|x| x.0).sum::<f64>() / 4.0;
                    let worst_se = vs.iter().map(|x| x.1).fold(0.0, f64::max);
                    let block_se = (vs.iter().map(|x| x.1 * x.1).sum::<f64>()).sqrt() / 4.0;
                    (mx - mn <= tol * (mean.abs() + under) + 3.0 * worst_se + abs_tol)
                        .then_some((mean, block_se, under))
                } else {
                    None
                };
                match merged {
                    Some((m, e, u)) => next[by * half + bx] = Some((m, e, true, u)),
                    None => {
                        for (q, k) in kids.iter().enumerate() {
                            if k.is_some() {
                                let x = (2 * bx + (q & 1)) * size;
                                let y = (2 * by + (q >> 1)) * size;
                                leaves.push((x, y, size));
                            }
                        }
                    }
                }
            }
        }
        level = next;
        side = half;
        size *= 2;
    }
    for by in 0..side {
        for bx in 0..side {
            if level[by * side + bx].is_some() {
                leaves.push((bx * size, by * size, size));
            }
        }
    }
    leaves
}

/// Fits one isotropic Gaussian lobe plus a constant background near `d0`.
/// Returns the lobe, the background and the RMS residual of the fit region.
fn fit_peak(
    pts: &[DVec3],
    resid: &[f64],
    d0: DVec3,
    top: f64,
    b0: f64,
    min_r2: f64,
    max_r2: f64,
) -> Option<(Lobe, f64, f64)> {
    let (e1, e2) = tangent_basis(d0);
    // Initial guess from a log-quadratic fit over the samples above 20% of the peak.
    let amp = top - b0;
    let cos_r = 20f64.to_radians().cos();
    let mut ata = nalgebra::Matrix4::<f64>::zeros();
    let mut atb = nalgebra::Vector4::<f64>::zeros();
    let mut used = 0usize;
    let mut nearest_low = f64::INFINITY;
    for (w, &r) in pts.iter().zip(resid) {
        let c = w.dot(d0);
        if c < cos_r {
            continue;
        }
        let y = r - b0;
        let (u, v) = (w.dot(e1) / c, w.dot(e2) / c);
        if y > 0.2 * amp {
            let row = nalgebra::Vector4::new(1.0, u, v, u * u + v * v);
            let wt = (y / amp).powi(2);
            ata += wt * row * row.transpose();
            atb += wt * y.ln() * row;
            used += 1;
        } else if y < 0.5 * amp {
            nearest_low = nearest_low.min(u * u + v * v);
        }
    }
    let mut sigma2 = if nearest_low.is_finite() {
        // Half maximum is reached no farther than the nearest low sample.
        (nearest_low / (2.0 * std::f64::consts::LN_2)).max(min_r2)
    } else {
        (5f64.to_radians()).powi(2)
    };
    let (mut u0, mut v0, mut lnp) = (0.0, 0.0, amp.ln());
    if used >= 6 {
        if let Some(c) = ata.lu().solve(&atb) {
            if c[3] < 0.0 {
                let s2 = -1.0 / (2.0 * c[3]);
                let (uu, vv) = (c[1] * s2, c[2] * s2);
                if s2.is_finite() && uu.abs() < 0.3 && vv.abs() < 0.3 {
                    sigma2 = s2.max(min_r2);
                    u0 = uu;
                    v0 = vv;
                    lnp = c[0] + (uu * uu + vv * vv) / (2.0 * s2);
                }
            }
        }
    }
    let mut q = [lnp, u0, v0, sigma2.clamp(min_r2, max_r2).ln(), b0];
    let mut rms = 0.0;
    for _round in 0..2 {
        let sigma = q[3].exp().sqrt();
        let rad = (3.5 * sigma).clamp(1f64.to_radians(), 35f64.to_radians());
        let centre = (d0 + q[1] * e1 + q[2] * e2).normalize();
        let cos_rad = rad.cos();
        let idx: Vec<usize> = (0..pts.len())
            .filter(|&i| pts[i].dot(centre) > cos_rad)
            .collect();
        if idx.len() < 4 {
            break;
        }
        let (q2, r) = levenberg_marquardt(pts, resid, &idx, d0, e1, e2, q, min_r2, max_r2);
        q = q2;
        rms = r;
    }
    let dir = Dir::new(d0 + q[1] * e1 + q[2] * e2)?;
    let r2 = q[3].exp();
    let peak = q[0].exp();
    if !(r2.is_finite() && peak.is_finite()) {
        return None;
    }
    Some((Lobe { dir, r2, peak }, q[4], rms))
}

/// The peak model `b + p exp((d(u, v) . w - 1) / r2)` with `q = [ln p, u, v, ln r2, b]`,
/// its parameter-dependent parts computed once per parameter vector: the local fit evaluates
/// it on thousands of samples for every trial step.
struct PeakModel {
    d: DVec3,
    /// `d/du . w = (e1 - d (d . e1)) / |n| . w`, likewise for `v`, as vectors to dot with `w`.
    du: DVec3,
    dv: DVec3,
    p: f64,
    inv_r2: f64,
    b: f64,
}

impl PeakModel {
    fn new(q: &[f64; 5], d0: DVec3, e1: DVec3, e2: DVec3) -> PeakModel {
        let n = d0 + q[1] * e1 + q[2] * e2;
        let len = n.length();
        let d = n / len;
        PeakModel {
            d,
            du: (e1 - d * d.dot(e1)) / len,
            dv: (e2 - d * d.dot(e2)) / len,
            p: q[0].exp(),
            inv_r2: (-q[3]).exp(),
            b: q[4],
        }
    }
    /// Exponent and Gaussian factor toward `w`.
    #[inline]
    fn gauss(&self, w: DVec3) -> (f64, f64) {
        // `d . w <= 1` for unit vectors up to rounding, so the exponent is never positive.
        let e = ((self.d.dot(w) - 1.0) * self.inv_r2).clamp(-40.0, 0.0);
        (e, fast_exp(e))
    }
    #[inline]
    fn value(&self, w: DVec3) -> f64 {
        self.b + self.p * self.gauss(w).1
    }
    /// Value and analytic gradient with respect to `q`.
    #[inline]
    fn value_grad(&self, w: DVec3) -> (f64, [f64; 5]) {
        let (e, g) = self.gauss(w);
        let pg = self.p * g;
        let s = pg * self.inv_r2;
        // Where the exponent is clamped the model is flat in the shape parameters.
        let live = if e > -40.0 { 1.0 } else { 0.0 };
        (
            self.b + pg,
            [
                pg,
                live * s * self.du.dot(w),
                live * s * self.dv.dot(w),
                -live * pg * e,
                1.0,
            ],
        )
    }
}

/// Damped Gauss-Newton on the samples `idx`; returns the parameters and the RMS residual.
#[allow(clippy::too_many_arguments)]
fn levenberg_marquardt(
    pts: &[DVec3],
    y: &[f64],
    idx: &[usize],
    d0: DVec3,
    e1: DVec3,
    e2: DVec3,
    mut q: [f64; 5],
    min_r2: f64,
    max_r2: f64,
) -> ([f64; 5], f64) {
    let cost = |q: &[f64; 5]| -> f64 {
        let m = PeakModel::new(q, d0, e1, e2);
        idx.iter().map(|&i| (m.value(pts[i]) - y[i]).powi(2)).sum()
    };
    let mut c0 = cost(&q);
    let mut lambda = 1e-3;
    let (ln_min, ln_max) = (min_r2.ln(), max_r2.ln());
    // Accepted steps in a row that end on the widest allowed lobe. A candidate pressed
    // against that bound is background, not a peak (`fit_lobes` rejects it), and it crept
    // along the bound for all 25 iterations: a third of the lobe fit's time.
    const PINNED_STEPS: usize = 3;
    let mut pinned = 0;
    for _ in 0..25 {
        let model = PeakModel::new(&q, d0, e1, e2);
        let mut jtj = nalgebra::Matrix5::<f64>::zeros();
        let mut jtr = nalgebra::Vector5::<f64>::zeros();
        for &i in idx {
            let (f, g) = model.value_grad(pts[i]);
            let r = f - y[i];
            let j = nalgebra::Vector5::from(g);
            jtj += j * j.transpose();
            jtr += j * r;
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut a = jtj;
            for k in 0..5 {
                a[(k, k)] += lambda * jtj[(k, k)].max(1e-30);
            }
            let Some(step) = a.lu().solve(&(-jtr)) else {
                lambda *= 10.0;
                continue;
            };
            let mut qn = q;
            for k in 0..5 {
                qn[k] += step[k];
            }
            qn[3] = qn[3].clamp(ln_min, ln_max);
            let c1 = cost(&qn);
            if c1.is_finite() && c1 < c0 {
                let rel = (c0 - c1) / c0.max(1e-300);
                q = qn;
                c0 = c1;
                lambda = (lambda * 0.3).max(1e-9);
                pinned = if q[3] >= ln_max { pinned + 1 } else { 0 };
                improved = rel > 1e-7 && pinned < PINNED_STEPS;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    (q, (c0 / idx.len().max(1) as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn peak_model_gradient_matches_finite_differences() {
        use crate::bsdf::geom::Angles;
        let d0 = Angles::new(35.0, 20.0).dir().vec();
        let (e1, e2) = tangent_basis(d0);
        let q = [
            2.0f64.ln(),
            0.01,
            -0.02,
            4f64.to_radians().powi(2).ln(),
            0.1,
        ];
        let m = PeakModel::new(&q, d0, e1, e2);
        for k in 0..50 {
            let w = Angles::new(30.0 + (k % 7) as f64, 15.0 + (k / 7) as f64)
                .dir()
                .vec();
            let (f, g) = m.value_grad(w);
            assert!((f - m.value(w)).abs() < 1e-15);
            for (p, &gp) in g.iter().enumerate() {
                let h = 1e-6;
                let (mut qp, mut qm) = (q, q);
                qp[p] += h;
                qm[p] -= h;
                let fd = (PeakModel::new(&qp, d0, e1, e2).value(w)
                    - PeakModel::new(&qm, d0, e1, e2).value(w))
                    / (2.0 * h);
                assert!(
                    (fd - gp).abs() < 1e-6 * (1.0 + gp.abs()),
                    "{k} {p}: {fd} vs {gp}"
                );
            }
        }
    }

    #[test]
    fn volume_matches_numeric_integral() {
        let l = Lobe {
            dir: Dir::FRONT_NORMAL,
            r2: 0.05,
            peak: 2.0,
        };
        // Integrate over the sphere in theta.
        let steps = 20000;
        let mut s = 0.0;
        for k in 0..steps {
            let t = (k as f64 + 0.5) / steps as f64 * PI;
            s += l.peak * ((t.cos() - 1.0) / l.r2).exp() * 2.0 * PI * t.sin() * PI / steps as f64;
        }
        let v = l.peak * volume_factor(l.r2);
        assert!((s - v).abs() < 1e-6 * s, "{s} vs {v}");
        assert!((l.volume() - v).abs() < 1e-9 * v);
    }

    #[test]
    fn square_map_round_trips() {
        for &(t, p) in &[(5.0, 10.0), (45.0, 200.0), (85.0, 330.0)] {
            let w = crate::bsdf::geom::Angles::new(t, p).dir().vec();
            let (sx, sy) = to_square(w);
            let back = from_square(sx, sy, 1.0);
            assert!((back - w).length() < 1e-9, "{w:?} -> {back:?}");
        }
    }

    #[test]
    fn hemisphere_fraction_matches_numeric_integral() {
        for &(elev_deg, sigma_deg) in &[
            (0.0, 3.0),
            (3.0, 6.0),
            (10.0, 5.0),
            (30.0, 20.0),
            (20.0, 40.0),
            (60.0, 10.0),
        ] {
            let r2 = f64::to_radians(sigma_deg).powi(2);
            let d = crate::bsdf::geom::Angles::new(90.0 - elev_deg, 0.0).dir();
            let l = Lobe {
                dir: d,
                r2,
                peak: 1.0,
            };
            // Integrate over the upper hemisphere on a fine theta-phi grid.
            let (nt, np) = (600, 1200);
            let mut s = 0.0;
            for i in 0..nt {
                let t = (i as f64 + 0.5) / nt as f64 * PI / 2.0;
                for j in 0..np {
                    let p = (j as f64 + 0.5) / np as f64 * 2.0 * PI;
                    let w = DVec3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos());
                    s += l.value(w) * t.sin() * (PI / 2.0 / nt as f64) * (2.0 * PI / np as f64);
                }
            }
            let v = l.volume();
            assert!(
                (v / s - 1.0).abs() < 2e-3,
                "elev {elev_deg} sigma {sigma_deg}: {v} vs {s}"
            );
        }
    }

    #[test]
    fn tabulated_fraction_matches_quadrature() {
        for i in 0..40 {
            for j in 0..30 {
                let z = (i as f64 / 40.0).powi(2);
                let r2 = (0.02 + j as f64 * 0.7).to_radians().powi(2);
                let (a, b) = (hemisphere_fraction(z, r2), hemisphere_fraction_exact(z, r2));
                assert!((a - b).abs() < 2e-3, "z {z} r2 {r2}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn nnls_matches_brute_force_over_supports() {
        // Small problems with a few negative unconstrained solutions: the best of all
        // 2^m supports (each solved unconstrained, kept if non-negative) is the optimum.
        for seed in 0..20u64 {
            let (rows, m) = (12, 5);
            let a = nalgebra::DMatrix::<f64>::from_fn(rows, m, |i, j| {
                super::super::synth::gauss(seed, (i * m + j) as u64)
            });
            let y = nalgebra::DVector::<f64>::from_fn(rows, |i, _| {
                super::super::synth::gauss(seed + 100, i as u64)
            });
            let g = a.transpose() * &a;
            let b = a.transpose() * &y;
            let x = nnls_gram(&g, &b).unwrap();
            let obj =
                |x: &[f64]| (&a * nalgebra::DVector::from_column_slice(x) - &y).norm_squared();
            assert!(x.iter().all(|&v| v >= 0.0));
            let mut best = f64::INFINITY;
            for mask in 0u32..(1 << m) {
                let set: Vec<usize> = (0..m).filter(|&j| mask >> j & 1 == 1).collect();
                let mut xs = vec![0.0; m];
                if !set.is_empty() {
                    let sub = a.select_columns(set.iter());
                    let Some(z) = (sub.transpose() * &sub).lu().solve(&(sub.transpose() * &y))
                    else {
                        continue;
                    };
                    if z.iter().any(|&v| v < 0.0) {
                        continue;
                    }
                    for (k, &j) in set.iter().enumerate() {
                        xs[j] = z[k];
                    }
                }
                best = best.min(obj(&xs));
            }
            assert!(
                obj(&x) <= best * (1.0 + 1e-8) + 1e-12,
                "seed {seed}: {} vs {best}",
                obj(&x)
            );
        }
    }

    #[test]
    fn quadtree_merges_constant_grid() {
        let n = 16;
        let v = vec![1.0; n * n];
        let k = vec![true; n * n];
        let leaves = quadtree_leaves(&v, &vec![0.0; n * n], &k, &vec![0.0; n * n], n, 0.1);
        assert_eq!(leaves.len(), 4);
        let area: usize = leaves.iter().map(|l| l.2 * l.2).sum();
        assert_eq!(area, n * n);
    }
}
