//! Bounded local minimisers for the fit's one- and two-dimensional nonlinear searches.
//!
//! Hand-written because they are the product's edge: each objective evaluation streams up to
//! millions of samples, so what matters is few evaluations, exact respect of bounds (a trial
//! point outside them is never evaluated) and an honest convergence test afterwards.
//!
//! * [`minimise_1d`]: downhill bracketing from a start, then Brent's parabolic/golden search.
//! * [`nelder_mead_2d`]: Nelder–Mead with vertices projected into the box.
//! * [`newton_check`]: finite-difference gradient and Hessian at the result; the projected
//!   Newton step measures how far the minimum could still be (the "final gradient" test).

/// Result of a local search.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Local<const N: usize> {
    pub x: [f64; N],
    pub f: f64,
    pub evals: usize,
}

fn clamp(x: f64, lo: f64, hi: f64) -> f64 {
    x.max(lo).min(hi)
}

/// Minimises `f` on `[lo, hi]` starting at `x0`, walking downhill with growing steps from
/// `step` until the minimum is bracketed, then refining with Brent's method to `xtol`.
pub fn minimise_1d(
    f: &mut impl FnMut(f64) -> f64,
    x0: f64,
    step: f64,
    lo: f64,
    hi: f64,
    xtol: f64,
    max_evals: usize,
) -> Local<1> {
    let mut evals = 0;
    let mut ev = |x: f64, evals: &mut usize| {
        *evals += 1;
        let v = f(x);
        if v.is_finite() {
            v
        } else {
            f64::INFINITY
        }
    };
    let x0 = clamp(x0, lo, hi);
    let f0 = ev(x0, &mut evals);
    let xp = clamp(x0 + step, lo, hi);
    let fp = ev(xp, &mut evals);
    let (mut a, mut b, mut fb, dir) = if fp <= f0 {
        (x0, xp, fp, 1.0)
    } else {
        let xm = clamp(x0 - step, lo, hi);
        let fm = ev(xm, &mut evals);
        if fm < f0 {
            (x0, xm, fm, -1.0)
        } else {
            // Already bracketed around x0.
            let (l, h) = (xm.min(xp), xm.max(xp));
            let r = brent(&mut |x| ev(x, &mut evals), l, x0, h, f0, xtol, max_evals);
            return Local {
                x: r.x,
                f: r.f,
                evals,
            };
        }
    };
    // Walk downhill from b in direction `dir`.
    let mut s = step;
    let c = loop {
        s *= 1.618;
        let xc = clamp(b + dir * s, lo, hi);
        if xc == b || evals >= max_evals {
            // At a bound: the minimum lies between a and the bound.
            break b;
        }
        let fc = ev(xc, &mut evals);
        if fc > fb {
            break xc;
        }
        a = b;
        b = xc;
        fb = fc;
    };
    let (l, h) = (a.min(c), a.max(c));
    if h - l <= xtol {
        return Local {
            x: [b],
            f: fb,
            evals,
        };
    }
    let r = brent(&mut |x| ev(x, &mut evals), l, b, h, fb, xtol, max_evals);
    Local {
        x: r.x,
        f: r.f,
        evals,
    }
}

/// Brent's method on `[a, c]` with a known interior point `b`, `fb = f(b)`. One loop, kept
/// whole so it reads against Brent (1973), ch. 5: golden-section steps with parabolic
/// interpolation where it is safe.
fn brent(
    f: &mut impl FnMut(f64) -> f64,
    mut a: f64,
    b: f64,
    mut c: f64,
    fb: f64,
    xtol: f64,
    max_evals: usize,
) -> Local<1> {
    const CG: f64 = 0.381_966_011_250_105_1;
    let (mut x, mut w, mut v) = (b, b, b);
    let (mut fx, mut fw, mut fv) = (fb, fb, fb);
    let mut d: f64 = 0.0;
    let mut e: f64 = 0.0;
    let mut evals = 0;
    while evals < max_evals {
        let m = 0.5 * (a + c);
        let tol1 = xtol * 0.5 + 1e-12 * x.abs();
        let tol2 = 2.0 * tol1;
        if (x - m).abs() <= tol2 - 0.5 * (c - a) {
            break;
        }
        let mut golden = true;
        if e.abs() > tol1 {
            // Parabola through x, w, v.
            let r = (x - w) * (fx - fv);
            let mut q = (x - v) * (fx - fw);
            let mut p = (x - v) * q - (x - w) * r;
            q = 2.0 * (q - r);
            if q > 0.0 {
                p = -p;
            }
            q = q.abs();
            if p.abs() < (0.5 * q * e).abs() && p > q * (a - x) && p < q * (c - x) {
                e = d;
                d = p / q;
                let u = x + d;
                if u - a < tol2 || c - u < tol2 {
                    d = if m >= x { tol1 } else { -tol1 };
                }
                golden = false;
            }
        }
        if golden {
            e = if x >= m { a - x } else { c - x };
            d = CG * e;
        }
        let u = if d.abs() >= tol1 {
            x + d
        } else {
            x + tol1.copysign(d)
        };
        let fu = f(u);
        evals += 1;
        if fu <= fx {
            if u >= x {
                a = x;
            } else {
                c = x;
            }
            (v, fv) = (w, fw);
            (w, fw) = (x, fx);
            (x, fx) = (u, fu);
        } else {
            if u < x {
                a = u;
            } else {
                c = u;
            }
            if fu <= fw || w == x {
                (v, fv) = (w, fw);
                (w, fw) = (u, fu);
            } else if fu <= fv || v == x || v == w {
                (v, fv) = (u, fu);
            }
        }
    }
    Local {
        x: [x],
        f: fx,
        evals,
    }
}

/// Nelder–Mead in two dimensions inside the box `[lo, hi]`; every trial vertex is projected
/// into the box before it is evaluated. Stops when the simplex is smaller than `xtol` in every
/// coordinate and its values agree to `ftol` (relative), or after `max_evals`.
// Bounds, tolerances and budgets are separate numbers on purpose (no options struct for
// three internal call sites). One loop over the simplex, kept whole (longer than most
// functions here) so it reads step by step against Lagarias et al. (1998): reflect, expand,
// contract, shrink.
#[allow(clippy::too_many_arguments)]
pub fn nelder_mead_2d(
    f: &mut impl FnMut([f64; 2]) -> f64,
    x0: [f64; 2],
    step: [f64; 2],
    lo: [f64; 2],
    hi: [f64; 2],
    xtol: f64,
    ftol: f64,
    max_evals: usize,
) -> Local<2> {
    let proj = |p: [f64; 2]| [clamp(p[0], lo[0], hi[0]), clamp(p[1], lo[1], hi[1])];
    let mut evals = 0;
    let mut ev = |p: [f64; 2], evals: &mut usize| {
        *evals += 1;
        let v = f(p);
        if v.is_finite() {
            v
        } else {
            f64::INFINITY
        }
    };
    let x0 = proj(x0);
    // Step away from a bound when the start sits on it, so the simplex is not degenerate.
    let mut pts = [x0, x0, x0];
    for k in 0..2 {
        let mut p = x0;
        p[k] = if x0[k] + step[k] <= hi[k] {
            x0[k] + step[k]
        } else {
            x0[k] - step[k]
        };
        pts[k + 1] = proj(p);
    }
    let mut vals = [0.0; 3];
    for k in 0..3 {
        vals[k] = ev(pts[k], &mut evals);
    }
    while evals < max_evals {
        // Order: best, middle, worst.
        let mut ord = [0usize, 1, 2];
        ord.sort_by(|&a, &b| vals[a].total_cmp(&vals[b]));
        pts = [pts[ord[0]], pts[ord[1]], pts[ord[2]]];
        vals = [vals[ord[0]], vals[ord[1]], vals[ord[2]]];
        let size = (0..2)
            .map(|k| {
                (pts[1][k] - pts[0][k])
                    .abs()
                    .max((pts[2][k] - pts[0][k]).abs())
            })
            .fold(0.0f64, f64::max);
        let fspread = vals[2] - vals[0];
        if size <= xtol && fspread <= ftol * vals[0].abs() + 1e-300 {
            break;
        }
        if size <= xtol * 1e-3 {
            break;
        }
        let cen = [0.5 * (pts[0][0] + pts[1][0]), 0.5 * (pts[0][1] + pts[1][1])];
        let along = |t: f64| {
            proj([
                cen[0] + t * (pts[2][0] - cen[0]),
                cen[1] + t * (pts[2][1] - cen[1]),
            ])
        };
        let xr = along(-1.0);
        let fr = ev(xr, &mut evals);
        if fr < vals[0] {
            let xe = along(-2.0);
            let fe = ev(xe, &mut evals);
            if fe < fr {
                pts[2] = xe;
                vals[2] = fe;
            } else {
                pts[2] = xr;
                vals[2] = fr;
            }
        } else if fr < vals[1] {
            pts[2] = xr;
            vals[2] = fr;
        } else {
            let (xc, fc) = if fr < vals[2] {
                let xc = along(-0.5);
                (xc, ev(xc, &mut evals))
            } else {
                let xc = along(0.5);
                (xc, ev(xc, &mut evals))
            };
            if fc < vals[2].min(fr) {
                pts[2] = xc;
                vals[2] = fc;
            } else {
                // Shrink toward the best vertex.
                for k in 1..3 {
                    pts[k] = proj([
                        pts[0][0] + 0.5 * (pts[k][0] - pts[0][0]),
                        pts[0][1] + 0.5 * (pts[k][1] - pts[0][1]),
                    ]);
                    vals[k] = ev(pts[k], &mut evals);
                }
            }
        }
    }
    let best = (0..3)
        .min_by(|&a, &b| vals[a].total_cmp(&vals[b]))
        .unwrap_or(0);
    Local {
        x: pts[best],
        f: vals[best],
        evals,
    }
}

/// Outcome of the finite-difference convergence test at a local result.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NewtonCheck<const N: usize> {
    /// Projected gradient (zero for a coordinate on a bound with the gradient pointing out).
    pub gradient: [f64; N],
    /// The projected Newton step `−H⁻¹g` on the free coordinates (infinite if `H` is not
    /// positive definite there).
    pub step: [f64; N],
    /// Whether every component of the Newton step is below the tolerance.
    pub ok: bool,
}

/// Finite-difference gradient and Hessian of `f` at `x` (inside `[lo, hi]`), and the projected
/// Newton step. `h` is the difference step in the search coordinates; `fx = f(x)`. The test
/// passes when the step is below `tol` in every free coordinate, or when the remaining possible
/// decrease `½ gᵀH⁻¹g` is below `ftol_abs` (the objective's rounding level). Kept whole:
/// the differences, the bound projection and the test share one stencil of evaluations.
// Bounds, tolerances and budgets are separate numbers on purpose (no options struct for
// three internal call sites).
#[allow(clippy::too_many_arguments)]
pub fn newton_check<const N: usize>(
    f: &mut impl FnMut([f64; N]) -> f64,
    x: [f64; N],
    fx: f64,
    lo: [f64; N],
    hi: [f64; N],
    h: f64,
    tol: f64,
    ftol_abs: f64,
) -> NewtonCheck<N> {
    let mut g = [0.0; N];
    let mut hess = [[0.0; N]; N];
    let mut free = [true; N];
    // Points are shifted inward so all differences stay inside the box.
    let mut xc = x;
    for k in 0..N {
        xc[k] = clamp(x[k], lo[k] + h, hi[k] - h);
    }
    let fc = if xc == x { fx } else { f(xc) };
    let shifted = |d: &[(usize, f64)]| {
        let mut p = xc;
        for &(k, s) in d {
            p[k] += s;
        }
        p
    };
    let mut fp = [0.0; N];
    let mut fm = [0.0; N];
    for k in 0..N {
        fp[k] = f(shifted(&[(k, h)]));
        fm[k] = f(shifted(&[(k, -h)]));
        g[k] = (fp[k] - fm[k]) / (2.0 * h);
        hess[k][k] = (fp[k] - 2.0 * fc + fm[k]) / (h * h);
    }
    for a in 0..N {
        for b in a + 1..N {
            let fpp = f(shifted(&[(a, h), (b, h)]));
            let fmm = f(shifted(&[(a, -h), (b, -h)]));
            let v = (fpp - fp[a] - fp[b] + 2.0 * fc - fm[a] - fm[b] + fmm) / (2.0 * h * h);
            hess[a][b] = v;
            hess[b][a] = v;
        }
    }
    // Project: a coordinate on its bound with the gradient pushing outward is fixed.
    for k in 0..N {
        let at_lo = x[k] <= lo[k] + 1e-9 * (hi[k] - lo[k]);
        let at_hi = x[k] >= hi[k] - 1e-9 * (hi[k] - lo[k]);
        if (at_lo && g[k] > 0.0) || (at_hi && g[k] < 0.0) {
            free[k] = false;
            g[k] = 0.0;
        }
    }
    let mut step = [0.0; N];
    let idx: Vec<usize> = (0..N).filter(|&k| free[k]).collect();
    let pd;
    match idx.len() {
        0 => pd = true,
        1 => {
            let k = idx[0];
            pd = hess[k][k] > 0.0;
            step[k] = if pd {
                -g[k] / hess[k][k]
            } else {
                f64::INFINITY
            };
        }
        _ => {
            let (a, b) = (idx[0], idx[1]);
            let det = hess[a][a] * hess[b][b] - hess[a][b] * hess[b][a];
            pd = hess[a][a] > 0.0 && det > 0.0;
            if pd {
                step[a] = -(hess[b][b] * g[a] - hess[a][b] * g[b]) / det;
                step[b] = -(hess[a][a] * g[b] - hess[b][a] * g[a]) / det;
            } else {
                step[a] = f64::INFINITY;
                step[b] = f64::INFINITY;
            }
        }
    }
    let decrease: f64 = -0.5 * (0..N).map(|k| g[k] * step[k]).sum::<f64>();
    let small_step = step.iter().all(|s| s.abs() <= tol);
    let gnorm = g.iter().map(|v| v.abs()).fold(0.0f64, f64::max);
    let ok = (pd && (small_step || decrease.abs() <= ftol_abs)) || gnorm * h <= ftol_abs;
    NewtonCheck {
        gradient: g,
        step,
        ok,
    }
}

/// Projected Newton iterations from `x0` (value `f0`) with finite-difference derivatives and a
/// backtracking line search, until [`newton_check`] passes or `max_iter` iterations. Near a
/// minimum this converges quadratically, so the all-samples stage needs a handful of Newton
/// steps instead of a full simplex search. Returns the point, whether the check passed, the
/// last check and the evaluations spent. When the Hessian is not positive definite or no step
/// decreases the objective, it stops early and reports the check as failed so the caller can
/// fall back to a derivative-free search.
// Bounds, tolerances and budgets are separate numbers on purpose (no options struct for
// three internal call sites).
#[allow(clippy::too_many_arguments)]
pub fn newton_polish<const N: usize>(
    f: &mut impl FnMut([f64; N]) -> f64,
    x0: [f64; N],
    f0: f64,
    lo: [f64; N],
    hi: [f64; N],
    h: f64,
    tol: f64,
    ftol_rel: f64,
    ftol_abs: f64,
    max_iter: usize,
) -> (Local<N>, NewtonCheck<N>) {
    let mut evals = 0usize;
    let mut ev = |p: [f64; N], evals: &mut usize| {
        *evals += 1;
        let v = f(p);
        if v.is_finite() {
            v
        } else {
            f64::INFINITY
        }
    };
    let (mut x, mut fx) = (x0, f0);
    let mut check;
    let mut iter = 0;
    loop {
        check = newton_check(
            &mut |p| ev(p, &mut evals),
            x,
            fx,
            lo,
            hi,
            h,
            tol,
            ftol_rel * fx + ftol_abs,
        );
        if check.ok || iter >= max_iter || check.step.iter().any(|s| !s.is_finite()) {
            break;
        }
        iter += 1;
        let mut t = 1.0;
        let mut accepted = false;
        for _ in 0..6 {
            let mut xn = x;
            for k in 0..N {
                xn[k] = clamp(x[k] + t * check.step[k], lo[k], hi[k]);
            }
            let fnew = ev(xn, &mut evals);
            if fnew <= fx {
                x = xn;
                fx = fnew;
                accepted = true;
                break;
            }
            t *= 0.5;
        }
        if !accepted {
            break;
        }
    }
    (Local { x, f: fx, evals }, check)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn brent_finds_interior_minimum() {
        let mut f = |x: f64| (x - 0.3).powi(2) + 1.0;
        let r = minimise_1d(&mut f, -2.0, 0.2, -5.0, 5.0, 1e-9, 200);
        assert!((r.x[0] - 0.3).abs() < 1e-7, "{r:?}");
        assert!(r.evals < 60, "{r:?}");
    }

    #[test]
    fn one_d_respects_bounds() {
        let mut f = |x: f64| {
            assert!((0.0..=1.0).contains(&x));
            x
        };
        let r = minimise_1d(&mut f, 0.5, 0.1, 0.0, 1.0, 1e-9, 200);
        assert_eq!(r.x[0], 0.0);
    }

    #[test]
    fn nelder_mead_finds_rosenbrock_minimum() {
        let mut f = |p: [f64; 2]| 100.0 * (p[1] - p[0] * p[0]).powi(2) + (1.0 - p[0]).powi(2);
        let r = nelder_mead_2d(
            &mut f,
            [-1.0, 1.5],
            [0.3, 0.3],
            [-3.0, -3.0],
            [3.0, 3.0],
            1e-9,
            1e-14,
            2000,
        );
        assert!(
            (r.x[0] - 1.0).abs() < 1e-5 && (r.x[1] - 1.0).abs() < 1e-5,
            "{r:?}"
        );
        let c = newton_check(&mut f, r.x, r.f, [-3.0; 2], [3.0; 2], 1e-5, 1e-4, 1e-20);
        assert!(c.ok, "{c:?}");
    }

    #[test]
    fn newton_check_rejects_a_point_away_from_the_minimum() {
        let mut f = |p: [f64; 2]| (p[0] - 1.0).powi(2) + 3.0 * (p[1] + 0.5).powi(2);
        let f0 = f([0.5, 0.0]);
        let c = newton_check(
            &mut f,
            [0.5, 0.0],
            f0,
            [-3.0; 2],
            [3.0; 2],
            1e-4,
            1e-3,
            1e-20,
        );
        assert!(!c.ok);
        assert!(
            (c.step[0] - 0.5).abs() < 1e-6 && (c.step[1] + 0.5).abs() < 1e-6,
            "{c:?}"
        );
    }

    #[test]
    fn bound_minimum_passes_the_check() {
        let mut f = |p: [f64; 2]| p[0] + (p[1] - 0.2).powi(2);
        let r = nelder_mead_2d(
            &mut f,
            [0.5, 0.5],
            [0.1, 0.1],
            [0.0; 2],
            [1.0; 2],
            1e-9,
            1e-14,
            500,
        );
        assert!(r.x[0] < 1e-8, "{r:?}");
        let c = newton_check(&mut f, r.x, r.f, [0.0; 2], [1.0; 2], 1e-5, 1e-3, 1e-20);
        assert!(c.ok, "{c:?}");
    }
}
