//! Tail lobes around the strongest peak, fitted with the peaks by non-negative least squares.

use super::*;

/// Growth of sigma from one tail rung to the next.
pub const TAIL_RATIO: f64 = 1.5;

/// Tail lobes are kept only when they bring the fit's objective to at most this fraction
/// of what the peaks alone reach.
pub(super) const TAIL_MIN_GAIN: f64 = 0.5;

/// Broadest tail lobe, degrees: beyond it the background grid resolves the shape.
pub(super) const TAIL_MAX_SIGMA_DEG: f64 = 40.0;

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
pub(super) fn fit_tails(
    pts: &[DVec3],
    vals: &[f64],
    cells: &[usize],
    count: &[usize],
    lobes: &mut Vec<Lobe>,
    opts: &LobeOptions,
) {
    let npeaks = lobes.len();
    let shapes = dictionary(lobes, opts);
    if shapes.len() == npeaks {
        return;
    }
    let Some(ne) = NormalEquations::of(pts, vals, cells, count, &shapes, opts.tail_eps) else {
        return;
    };
    let m = shapes.len() + 1;
    let Some(x) = nnls_gram(&ne.g, &ne.b) else {
        return;
    };
    if !x[..m - 1].iter().any(|&v| v > 0.0) || !ne.tails_pay(&x, npeaks) {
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

/// The peaks' shapes (centre, sigma squared) followed by the tail dictionary's rungs around
/// the main peak (`lobes[0]`).
fn dictionary(lobes: &[Lobe], opts: &LobeOptions) -> Vec<(DVec3, f64)> {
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
    shapes
}

/// The weighted least-squares problem of the lobes' heights as normal equations
/// `G = A^T W A`, `b = A^T W y`, `c = y^T W y`. Its columns are the shapes and one more, a
/// Lambertian DSF (`|cos|`): a diffuse part is fitted with it and not with the broad rungs,
/// and then left to the background grid (lobes that sit on the peak would carry diffuse
/// energy along with the peak across incidences).
struct NormalEquations {
    g: nalgebra::DMatrix<f64>,
    b: nalgebra::DVector<f64>,
    c: f64,
}

impl NormalEquations {
    /// `None` for a set without weight or signal. Kept whole: the weights, the blocked
    /// accumulation and its fixed-order reduction are one computation (split, they would
    /// need the block buffers passed around).
    fn of(
        pts: &[DVec3],
        vals: &[f64],
        cells: &[usize],
        count: &[usize],
        shapes: &[(DVec3, f64)],
        eps: f64,
    ) -> Option<NormalEquations> {
        let m = shapes.len() + 1;
        // The objective is the sum of two normalised mean squares: relative error (what the
        // log metric sees, the tail) and error relative to the set's RMS value (what the
        // relative RMS sees, the peak). Relative error alone trades the apex for the
        // shoulders where the isotropic lobes cannot follow a lobe squeezed toward the
        // horizon.
        let (sw, swy2) = vals
            .iter()
            .zip(cells)
            .fold((0.0, 0.0), |(a, b), (&y, &cell)| {
                let om = 1.0 / count[cell].max(1) as f64;
                (a + om, b + om * y * y)
            });
        if !(sw > 0.0 && swy2 > 0.0) {
            return None;
        }
        let abs_w = sw / swy2;
        // Accumulated with one matrix product per block of samples (a rank-1 update per
        // sample costs far more on ~80,000-point sets with ~80 columns). Fixed spans of
        // samples are summed in parallel and their results added in order, so the fit is
        // bit-identical whatever the thread count or scheduling (a rayon fold/reduce splits
        // where work-stealing happens to).
        const BLOCK: usize = 256;
        const SPAN: usize = 16 * BLOCK;
        // With each column's far cosine: a sample far from a narrow rung (most of them)
        // costs a dot product there, not an `exp`; the entry is 0 either way.
        let columns: Vec<(DVec3, f64, f64)> = shapes
            .iter()
            .map(|&(d, r2)| (d, 1.0 / r2, far_cosine(r2, -40.0)))
            .collect();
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
                    // Rows scaled by sqrt(weight), so A^T A carries the weights; rows past
                    // the end of a short last block stay zero.
                    a.fill(0.0);
                    ys.fill(0.0);
                    for (r, &w) in chunk.iter().enumerate() {
                        let k = si * SPAN + bi * BLOCK + r;
                        let (y, cell) = (vals[k], cells[k]);
                        let scale = y.max(0.0) + eps * dsf_weight(w.z);
                        let wt = (1.0 / (scale * scale) + abs_w) / count[cell].max(1) as f64;
                        let sq = wt.sqrt();
                        for (j, (d, inv_r2, far)) in columns.iter().enumerate() {
                            let cos = d.dot(w);
                            if cos < *far {
                                continue;
                            }
                            let e = (cos - 1.0) * inv_r2;
                            a[(r, j)] = if e > -40.0 { sq * fast_exp(e) } else { 0.0 };
                        }
                        a[(r, m - 1)] = sq * dsf_weight(w.z);
                        ys[r] = sq * y;
                        c += wt * y * y;
                    }
                    // A^T as its own matrix: nalgebra hands `gemm` to matrixmultiply's
                    // blocked kernel, where `gemm_tr` takes one column dot product per entry.
                    let at = a.transpose();
                    g.gemm(1.0, &at, &a, 1.0);
                    b.gemv_tr(1.0, &a, &ys, 1.0);
                }
                (g, b, c)
            })
            .collect();
        let mut ne = NormalEquations {
            g: nalgebra::DMatrix::<f64>::zeros(m, m),
            b: nalgebra::DVector::<f64>::zeros(m),
            c: 0.0,
        };
        for (gs, bs, cs) in &span_sums {
            ne.g += gs;
            ne.b += bs;
            ne.c += cs;
        }
        Some(ne)
    }

    /// The objective at heights `x`.
    fn objective(&self, x: &[f64]) -> f64 {
        let xv = nalgebra::DVector::<f64>::from_column_slice(x);
        self.c - 2.0 * self.b.dot(&xv) + xv.dot(&(&self.g * &xv))
    }

    /// Whether the heights `x` (peaks, tails and diffuse) cut the objective by a clear factor
    /// below the peaks' heights and the diffuse column alone: a peak that is Gaussian to
    /// begin with (a redirecting film's beam) gains little from tail lobes, which would only
    /// add lobes to transport and to every tree cell.
    fn tails_pay(&self, x: &[f64], npeaks: usize) -> bool {
        let m = self.b.len();
        let base: Vec<usize> = (0..npeaks).chain(std::iter::once(m - 1)).collect();
        let sub_g = self.g.select_rows(base.iter()).select_columns(base.iter());
        let sub_b = self.b.select_rows(base.iter());
        let mut x_base = vec![0.0; m];
        if let Some(xb) = nnls_gram(&sub_g, &sub_b) {
            for (k, &j) in base.iter().enumerate() {
                x_base[j] = xb[k];
            }
        }
        let (j_full, j_base) = (self.objective(x), self.objective(&x_base));
        !(j_full.is_nan() || j_full > TAIL_MIN_GAIN * j_base)
    }
}

/// Non-negative least squares `min |A x - y|^2, x >= 0` from the normal equations
/// `G = A^T A`, `b = A^T y` (Lawson and Hanson's active-set method). `None` when a subproblem
/// cannot be solved.
pub(super) fn nnls_gram(
    g: &nalgebra::DMatrix<f64>,
    b: &nalgebra::DVector<f64>,
) -> Option<Vec<f64>> {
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
