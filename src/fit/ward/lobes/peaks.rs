//! Peak lobes: the local fit of one peak, elongated peaks as chains, and the joint refit of
//! overlapping peaks' heights.

use super::*;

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
pub(super) fn elongate(
    pts: &[DVec3],
    resid: &[f64],
    lobe: &Lobe,
    b: f64,
    min_r2: f64,
) -> Option<Vec<Lobe>> {
    let c = lobe.dir.vec();
    let (m, sa, sb) = ellipse(pts, resid, lobe, b, min_r2)?;
    if !(sa >= ELONGATED_RATIO * sb && sa < 0.6) {
        return None;
    }
    let shapes = chain_shapes(c, m, sa, sb);
    let r2 = sb * sb;
    let far = far_cosine(r2, -40.0);
    let chain_at = |w: DVec3| -> f64 {
        shapes
            .iter()
            .map(|&(d, g)| {
                let cos = d.dot(w);
                if cos < far {
                    return 0.0;
                }
                let e = (cos - 1.0) / r2;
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

/// The peak's ellipse from a weighted log-quadratic fit of the samples above a tenth of the
/// peak (gnomonic coordinates about the centre): its long axis (a unit tangent at the
/// centre) and its long and short widths (the short one at least `sqrt(min_r2)`). `None`
/// when too few samples or the fit is not a peak.
fn ellipse(
    pts: &[DVec3],
    resid: &[f64],
    lobe: &Lobe,
    b: f64,
    min_r2: f64,
) -> Option<(DVec3, f64, f64)> {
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
    let ax = eig.eigenvectors.column(k_long);
    let m = (ax[0] * e1 + ax[1] * e2).normalize();
    Some((m, sa, sb))
}

/// The chain's lobe centres along axis `m` through `c`, every `0.6 sb`, each with its weight
/// in the 1-D Gaussian of width `sqrt(sa^2 - sb^2)`: centre first, then outward (0, 1, -1,
/// 2, -2, ...), so the first lobe of a set's first peak is its main one, around which
/// `fit_tails` builds the tail ladder.
fn chain_shapes(c: DVec3, m: DVec3, sa: f64, sb: f64) -> Vec<(DVec3, f64)> {
    let st = (sa * sa - sb * sb).sqrt();
    let step = 0.6 * sb;
    let k = (3.0 * st / step).ceil() as i64;
    std::iter::once(0)
        .chain((1..=k).flat_map(|j| [j, -j]))
        .filter_map(|j| {
            let t = j as f64 * step;
            let g = (-(t * t) / (2.0 * st * st)).exp();
            let d = (c * t.cos() + m * t.sin()).normalize();
            // Only centres on the peak's side of the horizon (as the tail ladder's rungs).
            (g > 1e-3 && d.z * c.z.signum() > 0.0).then_some((d, g))
        })
        .collect()
}

/// Axis ratio from which a peak is tried as a chain ([`elongate`]).
pub(super) const ELONGATED_RATIO: f64 = 1.25;

/// Squared-error ratio below which the chain replaces the single lobe.
pub(super) const ELONGATED_GAIN: f64 = 0.5;

/// Refits the heights of overlapping peak lobes together. Each was fitted to what the
/// previous ones left, so where they overlap their sum overshoots; a joint non-negative least
/// squares over the samples near any peak, with a plane for the local background, fixes the
/// heights while keeping the fitted centres and widths.
pub(super) fn joint_amplitudes(pts: &[DVec3], vals: &[f64], lobes: &mut Vec<Lobe>) {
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

/// Noise level of the residual near `d0`, from differences of consecutive samples (in file
/// order) that are neighbours on the sphere (within 0.5 degrees), within 5 degrees of `d0`:
/// 1.4826 * median |difference| / sqrt 2. Path-ordered files (every pgII export) give many
/// such pairs; the signal changes little over 0.5 degrees, so this measures the noise and not
/// the misfit of the lobes found so far. Zero when there are too few pairs.
pub(super) fn local_noise(pts: &[DVec3], resid: &[f64], d0: DVec3) -> f64 {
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

/// Fits one isotropic Gaussian lobe plus a constant background near `d0`.
/// Returns the lobe, the background and the RMS residual of the fit region.
pub(super) fn fit_peak(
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
pub(super) struct PeakModel {
    d: DVec3,
    /// `d/du . w = (e1 - d (d . e1)) / |n| . w`, likewise for `v`, as vectors to dot with `w`.
    du: DVec3,
    dv: DVec3,
    p: f64,
    inv_r2: f64,
    b: f64,
}

impl PeakModel {
    pub(super) fn new(q: &[f64; 5], d0: DVec3, e1: DVec3, e2: DVec3) -> PeakModel {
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
    pub(super) fn gauss(&self, w: DVec3) -> (f64, f64) {
        // `d . w <= 1` for unit vectors up to rounding, so the exponent is never positive.
        let e = ((self.d.dot(w) - 1.0) * self.inv_r2).clamp(-40.0, 0.0);
        (e, fast_exp(e))
    }
    #[cfg(test)]
    pub(super) fn value(&self, w: DVec3) -> f64 {
        self.value_of(self.gauss(w).1)
    }
    /// The value from this model's Gaussian factor toward a sample.
    #[inline]
    fn value_of(&self, g: f64) -> f64 {
        self.b + self.p * g
    }
    /// Value and analytic gradient with respect to `q`.
    #[cfg(test)]
    pub(super) fn value_grad(&self, w: DVec3) -> (f64, [f64; 5]) {
        self.value_grad_of(w, self.gauss(w))
    }
    /// [`PeakModel::value_grad`] from this model's `gauss(w)`, computed before.
    #[inline]
    fn value_grad_of(&self, w: DVec3, (e, g): (f64, f64)) -> (f64, [f64; 5]) {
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
pub(super) fn levenberg_marquardt(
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
    // The cost at `q`, keeping each sample's Gaussian factor: an accepted step's factors are
    // the next iteration's, so the Jacobian costs no second `exp` per sample (the same
    // arithmetic as evaluating them again, so the same bits).
    let cost = |q: &[f64; 5], gauss: &mut Vec<(f64, f64)>| -> f64 {
        let m = PeakModel::new(q, d0, e1, e2);
        gauss.clear();
        idx.iter()
            .map(|&i| {
                let eg = m.gauss(pts[i]);
                gauss.push(eg);
                (m.value_of(eg.1) - y[i]).powi(2)
            })
            .sum()
    };
    let mut gauss = Vec::with_capacity(idx.len());
    let mut trial = Vec::with_capacity(idx.len());
    let mut c0 = cost(&q, &mut gauss);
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
        for (&i, &eg) in idx.iter().zip(&gauss) {
            let (f, g) = model.value_grad_of(pts[i], eg);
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
            let c1 = cost(&qn, &mut trial);
            if c1.is_finite() && c1 < c0 {
                let rel = (c0 - c1) / c0.max(1e-300);
                q = qn;
                std::mem::swap(&mut gauss, &mut trial);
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
