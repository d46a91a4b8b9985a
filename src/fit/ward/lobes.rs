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
//!    refines them. The lobe is subtracted and the next peak is sought, so a non-Gaussian peak
//!    (a GGX tail, an elongated redirecting lobe) becomes a few lobes. The search stops when
//!    the next candidate is not clearly above its surroundings and the noise.
//! 2. **Background.** What remains is averaged on an equal-solid-angle grid (Lambert azimuthal
//!    then Shirley-Chiu), so noise and small negative values average out; cells without
//!    samples (the sample holder, the retro-reflection blind zone) are filled from their
//!    neighbours for a few cells, beyond that left empty. A quadtree merges smooth blocks and
//!    each block becomes one broad lobe carrying exactly the block's integral.
//!
//! Every lobe's volume (integral over the sphere) is what the mass transport moves.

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

impl Lobe {
    /// The lobe with the given centre and radius whose sphere integral is `volume`.
    pub fn from_volume(dir: Dir, r2: f64, volume: f64) -> Lobe {
        Lobe {
            dir,
            r2,
            peak: volume / volume_factor(r2),
        }
    }
    /// DSF contributed toward `w`.
    #[inline]
    pub fn value(&self, w: DVec3) -> f64 {
        let e = (self.dir.vec().dot(w) - 1.0) / self.r2;
        if e < -40.0 {
            0.0
        } else {
            self.peak * e.exp()
        }
    }
    /// Integral over the sphere (what transport moves).
    pub fn volume(&self) -> f64 {
        self.peak * volume_factor(self.r2)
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

/// RADIANCE's DSF to BSDF division, regularised at grazing angles (REFERENCE §5).
#[inline]
pub fn dsf_to_bsdf(dsf: f64, w: DVec3) -> f64 {
    dsf / (0.98 * w.z.abs() + 0.02)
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
}

impl Default for LobeOptions {
    fn default() -> Self {
        LobeOptions {
            max_peaks: 6,
            background_res: 32,
            merge_tolerance: 0.12,
            peak_contrast: 0.5,
            min_sigma_deg: 0.05,
        }
    }
}

/// How well the lobes reproduce one incident direction's samples.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct FitError {
    /// Solid-angle weighted relative RMS of the DSF: sqrt(sum w (m - d)^2 / sum w d^2).
    pub rel_rms: f64,
    /// Solid-angle weighted RMS of ln((m + f) / (d + f)) over samples with d > 0, f the floor.
    pub log_rms: f64,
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
    pub error: FitError,
    /// Smallest positive measured BSDF worth keeping as a floor (1st percentile of values
    /// between 1e-8 and 1/pi, as RADIANCE).
    pub floor: f64,
}

impl LobeSet {
    /// Sum of lobe volumes.
    pub fn volume(&self) -> f64 {
        self.lobes.iter().map(|l| l.volume()).sum()
    }
}

/// Lambert azimuthal (equal-area) then Shirley-Chiu: a point on `[0,1]^2` where equal areas
/// are equal solid angles (the hemisphere is 2 pi).
fn to_square(w: DVec3) -> (f64, f64) {
    let s = (1.0 + w.z.abs()).sqrt();
    shirley_chiu::disk_to_square((w.x / s).clamp(-1.0, 1.0), (w.y / s).clamp(-1.0, 1.0))
}

/// Inverse of [`to_square`] in the hemisphere of sign `zsign`.
fn from_square(sx: f64, sy: f64, zsign: f64) -> DVec3 {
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
        vals.push(s.value * w.z.abs());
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
    let mut first_amp = 0.0f64;
    let mut noise = 0.0f64;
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
        if amp <= opts.peak_contrast * b0
            || amp <= 4.0 * noise
            || (first_amp > 0.0 && amp < 0.02 * first_amp)
        {
            break;
        }
        let Some((lobe, b, rms)) = fit_peak(&pts, &resid, d0, top, b0, min_r2) else {
            break;
        };
        if lobe.peak <= 0.0 || !lobe.peak.is_finite() {
            break;
        }
        if first_amp == 0.0 {
            first_amp = lobe.peak;
        }
        noise = noise.max(rms);
        let _ = b;
        resid
            .par_iter_mut()
            .zip(pts.par_iter())
            .for_each(|(r, &w)| *r -= lobe.value(w));
        lobes.push(lobe);
    }
    let peaks = lobes.len();

    // 2. Background on the grid.
    let mut sum = vec![0.0f64; n * n];
    for (&c, &r) in cells.iter().zip(&resid) {
        sum[c] += r;
    }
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
    let bg: Vec<f64> = mean.iter().map(|m| m.unwrap_or(0.0).max(0.0)).collect();
    let known: Vec<bool> = mean.iter().map(|m| m.is_some()).collect();
    let zsign = detector_sign;
    for (x0, y0, size) in quadtree_leaves(&bg, &known, n, opts.merge_tolerance) {
        let mut vol = 0.0;
        let mut centroid = DVec3::ZERO;
        for iy in y0..y0 + size {
            for ix in x0..x0 + size {
                let v = bg[iy * n + ix];
                if v > 0.0 {
                    let w = from_square(
                        (ix as f64 + 0.5) / n as f64,
                        (iy as f64 + 0.5) / n as f64,
                        zsign,
                    );
                    vol += v * cell_omega;
                    centroid += v * w;
                }
            }
        }
        if vol <= 0.0 {
            continue;
        }
        let Some(dir) = Dir::new(centroid) else {
            continue;
        };
        let width = (cell_omega * (size * size) as f64).sqrt();
        let r2 = (0.7 * width).powi(2);
        lobes.push(Lobe::from_volume(dir, r2, vol));
    }

    // 3. Per-incident error, with solid-angle weights 1 / (samples in the cell).
    let model: Vec<f64> = pts.par_iter().map(|&w| dsf(&lobes, w)).collect();
    let (mut num, mut den, mut lsum, mut lw) = (0.0, 0.0, 0.0, 0.0);
    for i in 0..pts.len() {
        let w = 1.0 / count[cells[i]] as f64;
        let (m, d) = (model[i], vals[i]);
        num += w * (m - d).powi(2);
        den += w * d * d;
        if d > 0.0 {
            let f = floor * pts[i].z.abs();
            lsum += w * ((m + f) / (d + f)).ln().powi(2);
            lw += w;
        }
    }
    let error = FitError {
        rel_rms: if den > 0.0 { (num / den).sqrt() } else { 0.0 },
        log_rms: if lw > 0.0 { (lsum / lw).sqrt() } else { 0.0 },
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
    })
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
    v[k]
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
/// merge while their values agree within `tol` (relative to their mean, plus a small absolute
/// allowance so near-zero regions merge), up to 8x8 cells.
fn quadtree_leaves(v: &[f64], known: &[bool], n: usize, tol: f64) -> Vec<(usize, usize, usize)> {
    let vmax = v.iter().cloned().fold(0.0, f64::max);
    let abs_tol = 1e-3 * vmax;
    // Level 0: each cell is a leaf with its own value.
    let mut size = 1;
    let mut level: Vec<Option<(f64, bool)>> = (0..n * n).map(|c| Some((v[c], known[c]))).collect();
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
                let merged = if kids.iter().all(|k| matches!(k, Some((_, true)))) {
                    let vs: Vec<f64> = kids.iter().flatten().map(|k| k.0).collect();
                    let mx = vs.iter().cloned().fold(f64::MIN, f64::max);
                    let mn = vs.iter().cloned().fold(f64::MAX, f64::min);
                    let mean = vs.iter().sum::<f64>() / 4.0;
                    (mx - mn <= tol * mean + abs_tol).then_some(mean)
                } else {
                    None
                };
                match merged {
                    Some(m) => next[by * half + bx] = Some((m, true)),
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
    let mut q = [lnp, u0, v0, sigma2.max(min_r2).ln(), b0];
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
        let (q2, r) = levenberg_marquardt(pts, resid, &idx, d0, e1, e2, q, min_r2);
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

/// The peak model `b + p exp((d(u, v) . w - 1) / r2)` with `q = [ln p, u, v, ln r2, b]`.
#[inline]
fn peak_model(q: &[f64; 5], d0: DVec3, e1: DVec3, e2: DVec3, w: DVec3) -> f64 {
    let d = (d0 + q[1] * e1 + q[2] * e2).normalize();
    q[4] + q[0].exp() * ((d.dot(w) - 1.0) / q[3].exp()).max(-40.0).exp()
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
) -> ([f64; 5], f64) {
    let cost = |q: &[f64; 5]| -> f64 {
        idx.iter()
            .map(|&i| (peak_model(q, d0, e1, e2, pts[i]) - y[i]).powi(2))
            .sum()
    };
    let mut c0 = cost(&q);
    let mut lambda = 1e-3;
    let ln_min = min_r2.ln();
    for _ in 0..25 {
        let sigma = q[3].exp().sqrt();
        let h = [1e-6, 1e-4 * sigma, 1e-4 * sigma, 1e-5, 0.0];
        let mut jtj = nalgebra::Matrix5::<f64>::zeros();
        let mut jtr = nalgebra::Vector5::<f64>::zeros();
        for &i in idx {
            let w = pts[i];
            let f = peak_model(&q, d0, e1, e2, w);
            let r = f - y[i];
            let mut j = nalgebra::Vector5::<f64>::zeros();
            j[0] = f - q[4];
            for p in 1..4 {
                let mut qp = q;
                qp[p] += h[p];
                j[p] = (peak_model(&qp, d0, e1, e2, w) - f) / h[p];
            }
            j[4] = 1.0;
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
            qn[3] = qn[3].clamp(ln_min, (0.6f64).ln());
            let c1 = cost(&qn);
            if c1.is_finite() && c1 < c0 {
                let rel = (c0 - c1) / c0.max(1e-300);
                q = qn;
                c0 = c1;
                lambda = (lambda * 0.3).max(1e-9);
                improved = rel > 1e-10;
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
        assert!((s - l.volume()).abs() < 1e-6 * s, "{s} vs {}", l.volume());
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
    fn quadtree_merges_constant_grid() {
        let n = 16;
        let v = vec![1.0; n * n];
        let k = vec![true; n * n];
        let leaves = quadtree_leaves(&v, &k, n, 0.1);
        assert_eq!(leaves.len(), 4);
        let area: usize = leaves.iter().map(|l| l.2 * l.2).sum();
        assert_eq!(area, n * n);
    }
}
