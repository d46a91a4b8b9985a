//! The two separable searches of one side: reflection in `ln alpha_r` (1-D) and transmission
//! in `(ln alpha_t, ln(eta − 1))` (2-D).
//!
//! Each runs the same three stages:
//! 1. a cheap global grid on a small subsample (the profile objective is smooth but can have
//!    several basins, e.g. a narrow and a broad lobe);
//! 2. bounded local searches from the grid's best cells (its local minima first, then the best
//!    remaining cells) on a medium subsample, the multi-start;
//! 3. a tight bounded refinement of the best on all samples, followed by a finite-difference
//!    Newton check: the fit only counts as converged when the remaining Newton step is below
//!    tolerance *and* the best two restarts agree (same point or within 1% in objective).
//!
//! Logarithmic coordinates make the bounds scale-free: alpha spans three decades and `eta − 1`
//! runs from 1e-3 (a nearly undeviated sheet) to 2.

use super::problem::{refl_profile, trans_profile, ReflPoint, Threads, TransPoint};
use super::search::{minimise_1d, nelder_mead_2d, newton_polish, NewtonCheck};
use super::synth::uniform;
use super::FitOptions;
use rayon::prelude::*;

/// Roughness bounds. Below ~0.1 degree (0.0017) alpha is below the instrument's resolution.
pub const ALPHA_MIN: f64 = 0.0015;
pub const ALPHA_MAX: f64 = 1.0;
/// Bounds of `eta − 1` (the ratio eta_o / eta_i minus one).
pub const ETA_M1_MIN: f64 = 1e-3;
pub const ETA_M1_MAX: f64 = 2.0;

/// The default single-start guess (used by the multi-start comparison and for empty parts).
pub const DEFAULT_ALPHA: f64 = 0.2;
pub const DEFAULT_ETA: f64 = 1.5;

const GRID_1D: usize = 32;
const GRID_A: usize = 16;
const GRID_E: usize = 12;

/// Outcome of one component's search.
#[derive(Clone, Debug, PartialEq)]
pub struct ComponentFit {
    /// Nonlinear parameters: `[alpha_r]` or `[alpha_t, eta]`.
    pub nonlinear: Vec<f64>,
    /// Linear weights: `[kd, ksr·f0r, ksr·(1−f0r)]` or `[K]`.
    pub linear: Vec<f64>,
    /// Weighted residual Σ w r² on all samples at the result.
    pub residual: f64,
    /// `Σ w y²` on all samples (the residual of the zero model).
    pub yy: f64,
    /// The multi-start points from the grid, in natural parameters (`[alpha_r]` or
    /// `[alpha_t, eta]`), as the benchmark's peer needs them.
    pub starts: Vec<Vec<f64>>,
    /// Stage-2 objectives of every restart (on the refinement subsample), best first.
    pub restarts: Vec<f64>,
    /// The projected Newton step at the result, in search coordinates.
    pub newton_step: Vec<f64>,
    pub gradient_ok: bool,
    pub restarts_agree: bool,
    /// No samples, or no signal: the linear weights are 0 and the shape is not determined.
    pub empty: bool,
    /// Objective evaluations in all stages.
    pub evals: usize,
}

impl ComponentFit {
    pub fn converged(&self) -> bool {
        self.empty || (self.gradient_ok && self.restarts_agree)
    }
}

/// The final-gradient test: the projected Newton step is below 1e-3 in every log parameter
/// (0.1% in alpha and in eta − 1). The polish itself iterates to 1e-8 (or to the objective's
/// rounding level), so the reported minimum is as low as the data allow.
fn converged_step(step: &[f64]) -> bool {
    step.iter().all(|s| s.abs() <= 1e-3)
}

/// A deterministic subsample of about `target` points (all of them when there are fewer).
pub fn subsample<P: Copy>(pts: &[P], target: usize, seed: u64, salt: u64) -> Vec<P> {
    if pts.len() <= target {
        return pts.to_vec();
    }
    let p = target as f64 / pts.len() as f64;
    pts.iter()
        .enumerate()
        .filter(|(k, _)| uniform(seed, salt, *k as u64) < p)
        .map(|(_, v)| *v)
        .collect()
}

fn empty_refl(yy: f64) -> ComponentFit {
    ComponentFit {
        nonlinear: vec![DEFAULT_ALPHA],
        linear: vec![0.0; 3],
        residual: yy,
        yy,
        starts: Vec::new(),
        restarts: Vec::new(),
        newton_step: vec![0.0],
        gradient_ok: true,
        restarts_agree: true,
        empty: true,
        evals: 0,
    }
}

/// Start indices: grid local minima (best first) for up to half of the restarts, then the best
/// remaining cells. `neighbours(k)` lists a cell's neighbours.
fn pick_starts(f: &[f64], restarts: usize, neighbours: impl Fn(usize) -> Vec<usize>) -> Vec<usize> {
    let mut order: Vec<usize> = (0..f.len()).collect();
    order.sort_by(|&a, &b| f[a].total_cmp(&f[b]).then(a.cmp(&b)));
    let minima: Vec<usize> = order
        .iter()
        .copied()
        .filter(|&k| neighbours(k).iter().all(|&n| f[k] <= f[n]))
        .collect();
    let n_min = restarts.div_ceil(2).max(1);
    let mut starts: Vec<usize> = minima.into_iter().take(n_min).collect();
    for k in order {
        if starts.len() >= restarts {
            break;
        }
        if !starts.contains(&k) {
            starts.push(k);
        }
    }
    starts
}

fn agree(best: (f64, &[f64]), second: (f64, &[f64])) -> bool {
    let same_point = best
        .1
        .iter()
        .zip(second.1)
        .all(|(a, b)| (a - b).abs() <= 1e-2);
    same_point || second.0 - best.0 <= 0.01 * best.0.abs()
}

/// The reflection search of one side.
pub fn fit_reflection(pts: &[ReflPoint], opts: &FitOptions) -> ComponentFit {
    let yy: f64 = pts.iter().map(|p| p.w * p.y * p.y).sum();
    if pts.is_empty() || yy.is_nan() || yy <= 0.0 {
        return empty_refl(yy.max(0.0));
    }
    let (lo, hi) = (ALPHA_MIN.ln(), ALPHA_MAX.ln());
    let grid_pts = subsample(pts, opts.grid_samples, opts.seed, 11);
    let refine_pts = subsample(pts, opts.refine_samples, opts.seed, 12);
    let du = (hi - lo) / GRID_1D as f64;
    let mut evals = 0;
    // Grid cells and restarts on subsamples: one evaluation per thread, side by side (a
    // subsample is only a few chunks, too few to share well); on all samples, chunks in parallel.
    let f: Vec<f64> = (0..GRID_1D)
        .into_par_iter()
        .map(|k| refl_profile(&grid_pts, (lo + (k as f64 + 0.5) * du).exp(), Threads::One).0)
        .collect();
    evals += GRID_1D;
    let starts = pick_starts(&f, opts.restarts.max(1), |k| {
        let mut v = Vec::new();
        if k > 0 {
            v.push(k - 1);
        }
        if k + 1 < GRID_1D {
            v.push(k + 1);
        }
        v
    });
    let start_points: Vec<Vec<f64>> = starts
        .iter()
        .map(|&s| vec![(lo + (s as f64 + 0.5) * du).exp()])
        .collect();
    let locals: Vec<_> = starts
        .par_iter()
        .map(|&s| {
            let u0 = lo + (s as f64 + 0.5) * du;
            let mut obj = |u: f64| refl_profile(&refine_pts, u.exp(), Threads::One).0;
            minimise_1d(&mut obj, u0, du, lo, hi, 1e-4, 80)
        })
        .collect();
    evals += locals.iter().map(|r| r.evals).sum::<usize>();
    let mut results: Vec<(f64, f64)> = locals.iter().map(|r| (r.f, r.x[0])).collect();
    results.sort_by(|a, b| a.0.total_cmp(&b.0));
    let restarts_agree = results.len() < 2
        || agree(
            (results[0].0, &[results[0].1]),
            (results[1].0, &[results[1].1]),
        );
    let (u, check) = polish_reflection(pts, results[0].1, (lo, hi), yy, &mut evals);
    let (res, c) = refl_profile(pts, u.exp(), Threads::Many);
    let empty = c.iter().all(|&v| v == 0.0);
    ComponentFit {
        nonlinear: vec![u.exp()],
        linear: c.to_vec(),
        residual: res,
        yy,
        starts: start_points,
        restarts: results.iter().map(|r| r.0).collect(),
        newton_step: check.step.to_vec(),
        gradient_ok: check.ok || converged_step(&check.step),
        restarts_agree,
        empty,
        evals,
    }
}

/// Stage 3 of the reflection search on all samples: Newton polish from `u0` (log alpha_r),
/// with Brent then Newton again as the fallback.
fn polish_reflection(
    pts: &[ReflPoint],
    u0: f64,
    (lo, hi): (f64, f64),
    yy: f64,
    evals: &mut usize,
) -> (f64, NewtonCheck<1>) {
    let mut obj = |x: [f64; 1]| refl_profile(pts, x[0].exp(), Threads::Many).0;
    let f0 = obj([u0]);
    *evals += 1;
    let (mut r, mut check) = newton_polish(
        &mut obj,
        [u0],
        f0,
        [lo],
        [hi],
        1e-4,
        1e-3,
        1e-12,
        1e-14 * yy,
        8,
    );
    *evals += r.evals;
    if !converged_step(&check.step) {
        let mut obj1 = |u: f64| refl_profile(pts, u.exp(), Threads::Many).0;
        let b = minimise_1d(&mut obj1, r.x[0], 2e-3, lo, hi, 1e-8, 80);
        *evals += b.evals;
        let (r2, c2) = newton_polish(
            &mut obj,
            b.x,
            b.f,
            [lo],
            [hi],
            1e-4,
            1e-3,
            1e-12,
            1e-14 * yy,
            4,
        );
        *evals += r2.evals;
        (r, check) = (r2, c2);
    }
    (r.x[0], check)
}

fn empty_trans(yy: f64) -> ComponentFit {
    ComponentFit {
        nonlinear: vec![DEFAULT_ALPHA, DEFAULT_ETA],
        linear: vec![0.0],
        residual: yy,
        yy,
        starts: Vec::new(),
        restarts: Vec::new(),
        newton_step: vec![0.0, 0.0],
        gradient_ok: true,
        restarts_agree: true,
        empty: true,
        evals: 0,
    }
}

fn trans_at(pts: &[TransPoint], x: [f64; 2], threads: Threads) -> (f64, f64) {
    trans_profile(pts, x[0].exp(), 1.0 + x[1].exp(), threads)
}

/// The transmission search of one side: a grid over (log alpha_t, log(eta - 1)) on a
/// subsample picks the starts, Nelder–Mead refines each on a larger subsample, and Newton
/// polishes the best on all samples.
pub fn fit_transmission(pts: &[TransPoint], opts: &FitOptions) -> ComponentFit {
    let yy: f64 = pts.iter().map(|p| p.w * p.y * p.y).sum();
    if pts.is_empty() || yy.is_nan() || yy <= 0.0 {
        return empty_trans(yy.max(0.0));
    }
    let g = TransGrid::new();
    let grid_pts = subsample(pts, opts.grid_samples, opts.seed, 21);
    let refine_pts = subsample(pts, opts.refine_samples, opts.seed, 22);
    let mut evals = 0;
    // As in the reflection search: subsample evaluations side by side, one per thread.
    let f: Vec<f64> = (0..GRID_A * GRID_E)
        .into_par_iter()
        .map(|k| trans_at(&grid_pts, g.cell(k), Threads::One).0)
        .collect();
    evals += f.len();
    let starts = pick_starts(&f, opts.restarts.max(1), |k| g.neighbours(k));
    let start_points: Vec<Vec<f64>> = starts
        .iter()
        .map(|&s| {
            let c = g.cell(s);
            vec![c[0].exp(), 1.0 + c[1].exp()]
        })
        .collect();
    let locals: Vec<_> = starts
        .par_iter()
        .map(|&s| {
            let mut obj = |x: [f64; 2]| trans_at(&refine_pts, x, Threads::One).0;
            nelder_mead_2d(
                &mut obj,
                g.cell(s),
                [0.5 * g.d[0], 0.5 * g.d[1]],
                g.lo,
                g.hi,
                2e-3,
                1e-7,
                120,
            )
        })
        .collect();
    evals += locals.iter().map(|r| r.evals).sum::<usize>();
    let mut results: Vec<(f64, [f64; 2])> = locals.iter().map(|r| (r.f, r.x)).collect();
    results.sort_by(|a, b| a.0.total_cmp(&b.0));
    let restarts_agree =
        results.len() < 2 || agree((results[0].0, &results[0].1), (results[1].0, &results[1].1));
    let (x, check) = polish_transmission(pts, results[0].1, &g, yy, &mut evals);
    let (res, k) = trans_at(pts, x, Threads::Many);
    ComponentFit {
        nonlinear: vec![x[0].exp(), 1.0 + x[1].exp()],
        linear: vec![k],
        residual: res,
        yy,
        starts: start_points,
        restarts: results.iter().map(|r| r.0).collect(),
        newton_step: check.step.to_vec(),
        gradient_ok: check.ok || converged_step(&check.step),
        restarts_agree,
        empty: k == 0.0,
        evals,
    }
}

/// The start grid of the transmission search: `GRID_A x GRID_E` cells over the bounds of
/// (log alpha_t, log(eta - 1)).
struct TransGrid {
    lo: [f64; 2],
    hi: [f64; 2],
    /// Cell sizes.
    d: [f64; 2],
}

impl TransGrid {
    fn new() -> TransGrid {
        let lo = [ALPHA_MIN.ln(), ETA_M1_MIN.ln()];
        let hi = [ALPHA_MAX.ln(), ETA_M1_MAX.ln()];
        let d = [
            (hi[0] - lo[0]) / GRID_A as f64,
            (hi[1] - lo[1]) / GRID_E as f64,
        ];
        TransGrid { lo, hi, d }
    }

    /// Centre of cell `k` (alpha slowest).
    fn cell(&self, k: usize) -> [f64; 2] {
        let (a, e) = (k / GRID_E, k % GRID_E);
        [
            self.lo[0] + (a as f64 + 0.5) * self.d[0],
            self.lo[1] + (e as f64 + 0.5) * self.d[1],
        ]
    }

    /// The up to 8 cells around cell `k`.
    fn neighbours(&self, k: usize) -> Vec<usize> {
        let (a, e) = ((k / GRID_E) as i64, (k % GRID_E) as i64);
        let mut v = Vec::new();
        for da in -1..=1 {
            for de in -1..=1 {
                let (na, ne) = (a + da, e + de);
                if (da, de) != (0, 0)
                    && (0..GRID_A as i64).contains(&na)
                    && (0..GRID_E as i64).contains(&ne)
                {
                    v.push(na as usize * GRID_E + ne as usize);
                }
            }
        }
        v
    }
}

/// Stage 3 on all samples: Newton polish from `x0`; Nelder–Mead then Newton again as the
/// fallback (a fresh simplex at the best point also gets past a stall on a curved valley).
fn polish_transmission(
    pts: &[TransPoint],
    x0: [f64; 2],
    g: &TransGrid,
    yy: f64,
    evals: &mut usize,
) -> ([f64; 2], NewtonCheck<2>) {
    let (lo, hi) = (g.lo, g.hi);
    let mut obj = |x: [f64; 2]| trans_at(pts, x, Threads::Many).0;
    let f0 = obj(x0);
    *evals += 1;
    let (mut r, mut check) =
        newton_polish(&mut obj, x0, f0, lo, hi, 1e-4, 1e-8, 1e-15, 1e-16 * yy, 8);
    *evals += r.evals;
    for step in [2e-2, 3e-3] {
        if converged_step(&check.step) {
            break;
        }
        let n = nelder_mead_2d(&mut obj, r.x, [step, step], lo, hi, 1e-7, 1e-13, 200);
        *evals += n.evals;
        let (x, fx) = if n.f <= r.f { (n.x, n.f) } else { (r.x, r.f) };
        let (r2, c2) = newton_polish(&mut obj, x, fx, lo, hi, 1e-4, 1e-8, 1e-15, 1e-16 * yy, 4);
        *evals += r2.evals;
        (r, check) = (r2, c2);
    }
    (r.x, check)
}
