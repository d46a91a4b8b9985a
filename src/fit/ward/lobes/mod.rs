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

use super::field::LobeField;
use super::WardError;
use crate::bsdf::geom::{Component, Dir};
use crate::bsdf::measured::IncidentSet;
use glam::DVec3;
use rayon::prelude::*;
use serde::Serialize;
use std::f64::consts::PI;

mod background;
mod peaks;
mod tails;

use super::lobe::subtract_dsf;
pub use super::lobe::{
    dsf, dsf_to_bsdf, dsf_weight, hemisphere_fraction, hemisphere_fraction_exact, volume_factor,
    Lobe,
};
pub(crate) use super::lobe::{far_cosine, fast_exp, from_square, to_square};
use background::*;
use peaks::*;
pub use tails::TAIL_RATIO;
use tails::*;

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

/// An orthonormal tangent basis at `d`.
fn tangent_basis(d: DVec3) -> (DVec3, DVec3) {
    let helper = if d.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let e1 = d.cross(helper).normalize();
    let e2 = d.cross(e1);
    (e1, e2)
}

/// Fits lobes to one incident set: the peaks (with their tails), the constant part, then the
/// background on the grid, and the per-incident error of the result.
pub fn fit_lobes(set: &IncidentSet, opts: &LobeOptions) -> Result<LobeSet, WardError> {
    check_samples(set)?;
    let detector_sign = set.component.detector().sign();
    // Every sample passed, so the prepared set holds them all, in order. The background
    // grid's cells give the solid-angle weights too.
    let n = opts.background_res.max(4);
    let prepared = Prepared::new(set, n);
    let (mut lobes, mut resid) = peak_lobes(&prepared, opts);
    let peaks = lobes.len();
    let Prepared {
        pts,
        vals,
        cells,
        count,
        floor,
    } = prepared;

    // The constant part, then the background on the grid.
    let diffuse = diffuse_level(&pts, &resid, &cells, n * n);
    if diffuse > 0.0 {
        resid
            .par_iter_mut()
            .zip(pts.par_iter())
            .for_each(|(r, &w)| *r -= diffuse * dsf_weight(w.z));
    }
    let (mean, se) = cell_means(&cells, &count, &resid, n);
    let cell_omega = 2.0 * PI / (n * n) as f64;
    let measured_integral = measured_integral(&cells, &count, &vals, n, cell_omega);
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
    let mut background = block_lobes(&leaves, &bg, n, zsign, measured_integral);
    let targets = background_targets(&bg, &mean, &cells, &pts, n, zsign);
    refit_background(&mut background, &targets);
    let background_rel_rms = background_error(&background, &targets, &cells, &vals);
    lobes.extend(background);

    // Per-incident error, with solid-angle weights 1 / (samples in the cell), through the
    // bucketed field the interpolated sets use (the broad lobes tabulated, ~1e-3 of their
    // sum): the error report needs no more, and a plain sum over every lobe at every sample
    // costs a large share of the fit.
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

/// Refuses a set that is empty, holds a value that is not finite, or a sample outside the
/// component's detector hemisphere, naming the sample.
fn check_samples(set: &IncidentSet) -> Result<(), WardError> {
    if set.samples.is_empty() {
        return Err(WardError::EmptySet {
            incident: set.incident.angles(),
        });
    }
    let detector_sign = set.component.detector().sign();
    for (index, s) in set.samples.iter().enumerate() {
        if !s.value.is_finite() {
            return Err(WardError::BadSample {
                incident: set.incident.angles(),
                index,
                why: format!("value {} is not finite", s.value),
            });
        }
        if s.outgoing.z() * detector_sign < 0.0 {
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
    }
    Ok(())
}

/// The peak lobes (jointly re-weighted, with their tails when asked for) and the residual of
/// the values after them.
fn peak_lobes(p: &Prepared, opts: &LobeOptions) -> (Vec<Lobe>, Vec<f64>) {
    let (pts, vals) = (&p.pts, &p.vals);
    let mut resid = vals.clone();
    let mut lobes: Vec<Lobe> = Vec::new();
    let min_r2 = opts.min_sigma_deg.to_radians().powi(2);
    let max_r2 = opts.max_sigma_deg.to_radians().powi(2);
    let mut first_amp = 0.0f64;
    for _ in 0..opts.max_peaks {
        let Some(found) = next_peak(pts, &resid, opts, min_r2, max_r2, &mut first_amp) else {
            break;
        };
        subtract_dsf(&found, pts, &mut resid);
        lobes.extend(found);
    }
    if lobes.len() > 1 {
        joint_amplitudes(pts, vals, &mut lobes);
        resid.copy_from_slice(vals);
        subtract_dsf(&lobes, pts, &mut resid);
    }
    if opts.tail_widths > 0 && !lobes.is_empty() {
        fit_tails(pts, vals, &p.cells, &p.count, &mut lobes, opts);
        resid.copy_from_slice(vals);
        subtract_dsf(&lobes, pts, &mut resid);
    }
    (lobes, resid)
}

/// The lobes of the residual's highest peak (one, or a chain where it is elongated), or
/// `None` when what remains is background. `first_amp` holds the first peak's height.
fn next_peak(
    pts: &[DVec3],
    resid: &[f64],
    opts: &LobeOptions,
    min_r2: f64,
    max_r2: f64,
    first_amp: &mut f64,
) -> Option<Vec<Lobe>> {
    let (k, &top) = resid.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
    if top <= 0.0 {
        return None;
    }
    let d0 = pts[k];
    // Surroundings: the 10th percentile of residuals within 20 degrees.
    let cos_r = 20f64.to_radians().cos();
    let mut near: Vec<f64> = pts
        .iter()
        .zip(resid)
        .filter(|(w, _)| w.dot(d0) > cos_r)
        .map(|(_, &v)| v)
        .collect();
    if near.len() < 3 {
        return None;
    }
    let p10 = near.len() / 10;
    near.select_nth_unstable_by(p10, |a, b| a.total_cmp(b));
    let b0 = near[p10].max(0.0);
    let amp = top - b0;
    let noise = local_noise(pts, resid, d0);
    if amp <= opts.peak_contrast * b0
        || amp <= 4.0 * noise
        || (*first_amp > 0.0 && amp < 0.02 * *first_amp)
    {
        return None;
    }
    let (lobe, b, _rms) = fit_peak(pts, resid, d0, top, b0, min_r2, max_r2)?;
    // A fit that is not this candidate's peak (too broad, far away, or of another height)
    // ends the search: what remains is background.
    let sigma = lobe.r2.sqrt();
    if !(lobe.peak.is_finite() && lobe.peak > 0.3 * amp && lobe.peak < 3.0 * amp)
        || lobe.r2 >= 0.999 * max_r2
        || lobe.dir.vec().dot(d0).clamp(-1.0, 1.0).acos() > (2.0 * sigma).max(1f64.to_radians())
    {
        return None;
    }
    if *first_amp == 0.0 {
        *first_amp = lobe.peak;
    }
    Some(elongate(pts, resid, &lobe, b, min_r2).unwrap_or_else(|| vec![lobe]))
}

/// Each grid cell's mean residual (`None` where no sample fell, two passes inpainted) and the
/// standard error of the mean: merging tolerates differences the noise explains.
fn cell_means(
    cells: &[usize],
    count: &[usize],
    resid: &[f64],
    n: usize,
) -> (Vec<Option<f64>>, Vec<f64>) {
    let mut sum = vec![0.0f64; n * n];
    let mut sum2 = vec![0.0f64; n * n];
    for (&c, &r) in cells.iter().zip(resid) {
        sum[c] += r;
        sum2[c] += r * r;
    }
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
    (mean, se)
}

/// The measured values' integral over the hemisphere: cell means (inpainted), clamped at 0,
/// times the cell's solid angle.
fn measured_integral(
    cells: &[usize],
    count: &[usize],
    vals: &[f64],
    n: usize,
    cell_omega: f64,
) -> f64 {
    let mut vsum = vec![0.0f64; n * n];
    for (&c, &v) in cells.iter().zip(vals) {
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
}

/// One background lobe per quadtree block: the block's volume at its value-weighted
/// centroid, sigma [`BACKGROUND_SIGMA`] times the block's width.
fn block_lobes(
    leaves: &[(usize, usize, usize)],
    bg: &[f64],
    n: usize,
    zsign: f64,
    measured_integral: f64,
) -> Vec<Lobe> {
    let cell_omega = 2.0 * PI / (n * n) as f64;
    let mut background: Vec<Lobe> = Vec::with_capacity(leaves.len());
    for &(x0, y0, size) in leaves {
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
        let r2 = (BACKGROUND_SIGMA * width).powi(2);
        background.push(Lobe::from_volume(dir, r2, vol));
    }
    background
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
    /// `set` on a `background_res` grid. Samples on the wrong side or not finite are left
    /// out: [`fit_lobes`] refuses such a set before it prepares it, and scoring skips them.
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

    /// The quadrature as one point evaluates it (the form before the nodes were shared
    /// across a table row): the shared form must give the same bits.
    fn fraction_one_point(abs_z: f64, r2: f64) -> f64 {
        let sb = abs_z.clamp(0.0, 1.0);
        let cb = (1.0 - sb * sb).sqrt();
        if sb.asin() > 7.0 * r2.sqrt() {
            return 1.0;
        }
        let smax = (2.0 / r2).min(40.0);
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
            let e = super::super::lobe::fast_exp(-sv) * x * wgt;
            num += e * above;
            den += e;
        }
        if den > 0.0 {
            (num / den).clamp(0.0, 1.0)
        } else {
            1.0
        }
    }

    #[test]
    fn shared_quadrature_nodes_give_the_same_bits() {
        for i in 0..=60 {
            for j in 0..25 {
                let z = (i as f64 / 60.0).powi(3);
                let r2 = (0.01 * 1.45f64.powi(j)).to_radians().powi(2);
                let (a, b) = (hemisphere_fraction_exact(z, r2), fraction_one_point(z, r2));
                assert_eq!(a.to_bits(), b.to_bits(), "z {z} r2 {r2}: {a} vs {b}");
            }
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
