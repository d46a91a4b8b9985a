//! The background: the constant part, the equal-solid-angle grid's quadtree blocks as broad
//! lobes, and their heights refitted to the cell means.

use super::*;

/// RMS misfit of the background lobes at their targets, relative to the RMS of the set's
/// cell means (see [`FitQuality::background_rel_rms`]).
pub(super) fn background_error(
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
pub(super) const DIFFUSE_PERCENTILE: f64 = 0.02;

/// Outgoing theta beyond which cells do not take part in the constant level: grazing
/// values carry the most noise once divided by the cosine.
pub(super) const DIFFUSE_MAX_THETA_DEG: f64 = 80.0;

/// The constant BSDF level below what remains after the peaks (`resid`, DSF): the
/// [`DIFFUSE_PERCENTILE`] point of the grid cells' mean BSDF, over cells with at least
/// three samples within [`DIFFUSE_MAX_THETA_DEG`]. Cell means average the noise, so the
/// level is not pulled down by single negative samples; zero when the cells' low end is at
/// or below zero.
pub(super) fn diffuse_level(pts: &[DVec3], resid: &[f64], cells: &[usize], ncells: usize) -> f64 {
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
pub(super) fn background_targets(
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
pub(super) fn refit_background(lobes: &mut Vec<Lobe>, targets: &[(DVec3, f64, f64)]) {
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

/// Weight of the pull toward the moment-matched heights in [`refit_background`], relative
/// to each lobe's own term of the normal equations.
pub(super) const BACKGROUND_RIDGE: f64 = 0.05;

/// Background lobe sigma as a fraction of its quadtree block's width. Equal lobes one width
/// apart ripple by about `2 exp(-2 pi^2 f^2)` per dimension (1e-4 at 0.7, 0.5% at 0.55, 4% at
/// 0.45), and a narrower lobe blurs less across blocks of different sizes. 0.55 lowers the
/// log error at measured and unmeasured incidences against 0.7 (docs/benchmarks.md, the Ward
/// route's background lobes).
pub(super) const BACKGROUND_SIGMA: f64 = 0.55;

/// Fills empty cells from the mean of their known 8-neighbours, `passes` times.
pub(super) fn inpaint(mean: &mut [Option<f64>], n: usize, passes: usize) {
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
pub(super) fn quadtree_leaves(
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
