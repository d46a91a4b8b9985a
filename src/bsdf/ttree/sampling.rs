//! What a cell's value is under each [`Sampling`]: RADIANCE's plane of incident samples, the
//! adaptive Gauss-Legendre mean of a steep cell, and the midpoint means.

use super::build::*;
use super::*;

impl<F: Fn(Dir, Dir) -> f64 + Sync> Grid<'_, F> {
    /// The outgoing plane of incident cell `cell` as [`Sampling::Radiance`] fills it, for
    /// outgoing rows `0..rows` (the rest holds centre values): centre values first, then one
    /// pass in row-major order (outgoing x slowest) that replaces a steep cell by its mean at
    /// once, so a cell's later neighbours are tested against that mean, not its centre value
    /// (RADIANCE flags cells whose pairs with their centre-valued neighbours are all below the
    /// threshold, next to a replaced one).
    pub(super) fn radiance_plane(
        &self,
        cell: &[usize],
        inc: Dir,
        rows: usize,
    ) -> Result<Vec<f64>, TreeError> {
        let n = self.n;
        let inv = 1.0 / n as f64;
        let mut v = vec![0f64; n * n];
        for a in 0..n {
            for b in 0..n {
                let o = square_to_dir_on(
                    (a as f64 + 0.5) * inv,
                    (b as f64 + 0.5) * inv,
                    self.out_sign,
                );
                v[a * n + b] = self.call(inc, o)?;
            }
        }
        if !self.supersample {
            return Ok(v);
        }
        let steep = |x: f64, u: f64| (x - u).abs() > 0.35 * 0.5 * (x + u);
        for a in 0..rows.min(n) {
            for b in 0..n {
                let x = v[a * n + b];
                let mut flag = false;
                if a > 0 {
                    flag |= steep(x, v[(a - 1) * n + b]);
                }
                if a + 1 < n {
                    flag |= steep(x, v[(a + 1) * n + b]);
                }
                if b > 0 {
                    flag |= steep(x, v[a * n + b - 1]);
                }
                if b + 1 < n {
                    flag |= steep(x, v[a * n + b + 1]);
                }
                if flag {
                    v[a * n + b] = self.cell_mean(cell, inc, a, b)?;
                }
            }
        }
        Ok(v)
    }

    /// The outgoing directions [`Grid::gauss_mean_at`] samples in cell `(oa, ob)`: the 2 × 2
    /// rule's 4, then the 16 of the rule on each quarter, in summation order. They depend on
    /// the outgoing cell only, so the builder makes them once per box for all its incident
    /// cells.
    pub(super) fn gauss_points(&self, oa: usize, ob: usize) -> GaussPoints {
        let inv = 1.0 / self.n as f64;
        let h = 0.5 / 3f64.sqrt();
        let mut out = [Dir::FRONT_NORMAL; 20];
        let mut k = 0;
        for parts in [1usize, 2] {
            let step = 1.0 / parts as f64;
            for pu in 0..parts {
                for pt in 0..parts {
                    for du in [0.5 - h, 0.5 + h] {
                        for dt in [0.5 - h, 0.5 + h] {
                            out[k] = square_to_dir_on(
                                (oa as f64 + (pu as f64 + du) * step) * inv,
                                (ob as f64 + (pt as f64 + dt) * step) * inv,
                                self.out_sign,
                            );
                            k += 1;
                        }
                    }
                }
            }
        }
        out
    }

    /// [`Sampling::CellCentres`]' mean of a steep outgoing cell with the incident
    /// direction `inc` held, given its centre value and its [`Grid::gauss_points`]: the 2 × 2 Gauss-Legendre rule (exact
    /// for cubics in each coordinate; on a Gaussian lobe whose sigma is 0.8 cell widths it is
    /// within 0.3% where 4 × 4 midpoints were 0.7% off), and where that differs from the
    /// centre value by more than [`GAUSS_REFINE`] (the lobe is narrower than the cell), the
    /// same rule on each quarter of the cell (16 calls; within 0.2% down to sigma 0.3
    /// cells). Steep cells are nearly half of a frosted-glass transmission tree at `-g 6`,
    /// and 4 calls instead of 16 for most of them cut its build time by about half.
    pub(super) fn gauss_mean_at(
        &self,
        inc: Dir,
        pts: &GaussPoints,
        centre: f64,
    ) -> Result<f64, TreeError> {
        let mean_over = |dirs: &[Dir]| -> Result<f64, TreeError> {
            let mut sum = 0.0;
            for &o in dirs {
                sum += self.call(inc, o)?;
            }
            Ok(sum / dirs.len() as f64)
        };
        let g = mean_over(&pts[..4])?;
        let m = g.abs().max(centre.abs());
        if m > 0.0 && (g - centre).abs() > GAUSS_REFINE * m {
            mean_over(&pts[4..])
        } else {
            Ok(g)
        }
    }

    /// The mean of a steep cell under [`Sampling::Radiance`]: 4 × 4 outgoing and 4 × 4
    /// incident sub-cell centres of incident cell `cell` (for [`Sampling::CellCentres`],
    /// 4 × 4 outgoing sub-cell centres at `inc`; the builder itself uses
    /// [`Grid::gauss_mean_at`] there).
    pub(super) fn cell_mean(
        &self,
        cell: &[usize],
        inc: Dir,
        oa: usize,
        ob: usize,
    ) -> Result<f64, TreeError> {
        let inv = 1.0 / self.n as f64;
        let (nx, ny, no) = match self.sampling {
            Sampling::CellCentres => (1, 1, 4),
            Sampling::Radiance if self.rank == 3 => (SUB_IN_X, SUB_IN_Y, SUB_OUT),
            Sampling::Radiance => (SUB_IN_X, SUB_IN_X, SUB_OUT),
        };
        let mut incs = Vec::with_capacity(nx * ny);
        for p in 0..nx {
            for q in 0..ny {
                incs.push(match self.sampling {
                    Sampling::CellCentres => inc,
                    Sampling::Radiance => self.incident_at(
                        cell,
                        (p as f64 + 0.5) / nx as f64,
                        (q as f64 + 0.5) / ny as f64,
                    ),
                });
            }
        }
        let mut sum = 0.0;
        for &i in &incs {
            for u in 0..no {
                for t in 0..no {
                    let o = square_to_dir_on(
                        (oa as f64 + (u as f64 + 0.5) / no as f64) * inv,
                        (ob as f64 + (t as f64 + 0.5) / no as f64) * inv,
                        self.out_sign,
                    );
                    sum += self.call(i, o)?;
                }
            }
        }
        Ok(sum / (no * no * incs.len()) as f64)
    }
}

/// Relative difference between a steep cell's 2 × 2 Gauss mean and its centre value above
/// which [`Sampling::CellCentres`] refines the mean on the cell's quarters. In flat
/// coordinates a Gaussian lobe 0.8 cell widths wide differs by 13.5% with its 2 × 2 mean
/// within 0.3%, but the equal-area square map has kinks (its diagonals, the centre), across
/// which the rule loses its order, so the threshold is set well below that difference: at 5%
/// the mean is no worse than 4 × 4 midpoints on lobes 0.3-2 cells wide (the unit test) at
/// about a third of the calls (docs/benchmarks.md, the adaptive Gauss-Legendre row).
pub(super) const GAUSS_REFINE: f64 = 0.05;

/// A steep cell's Gauss points ([`Grid::gauss_points`]).
pub(super) type GaussPoints = [Dir; 20];

/// Sub-cell centres per dimension of a steep cell's mean under [`Sampling::Radiance`]:
/// incident (x and y) and outgoing (square x and y). RADIANCE's 64 random samples are an
/// unbiased estimate of the 4-D cell mean; goniod's midpoint rule falls slightly below it on
/// Walter lobes (mean difference in units of RADIANCE's sampling sigma, over the super-sampled
/// cells of `tests/interop_ttree_sampling.rs`): 2 × 2 incident × 8 × 8 outgoing −0.2 to −0.5;
/// 4 × 4 × 4 × 4 (256 calls, chosen) −0.13 to −0.17; 4 × 4 × 8 × 8 (1024 calls, 4× the
/// cost) −0.05 to −0.1. Incident resolution matters more than outgoing.
pub(super) const SUB_IN_X: usize = 4;
pub(super) const SUB_IN_Y: usize = 4;
pub(super) const SUB_OUT: usize = 4;
