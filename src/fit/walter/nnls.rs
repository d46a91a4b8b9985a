//! Non-negative least squares for the few linear weights of the Walter model.
//!
//! The fit never holds a sample-sized design matrix: the objective streams the samples once and
//! accumulates the normal equations (a Gram matrix `G = XᵀWX` and `r = XᵀWy`, at most 3 × 3).
//! With so few unknowns the exact NNLS solution is found by enumerating the active sets: the
//! problem is a convex quadratic, so the best feasible unconstrained solution over all subsets of
//! free variables is the global constrained minimum. That is exact, branch-light and needs no
//! tolerance-driven iteration (unlike Lawson–Hanson), which keeps the objective smooth in the
//! nonlinear parameters.

/// Normal equations of a weighted linear least-squares problem with `N` unknowns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Normal<const N: usize> {
    /// `XᵀWX` (symmetric).
    pub g: [[f64; N]; N],
    /// `XᵀWy`.
    pub r: [f64; N],
    /// `yᵀWy`.
    pub yy: f64,
}

impl<const N: usize> Default for Normal<N> {
    fn default() -> Self {
        Normal {
            g: [[0.0; N]; N],
            r: [0.0; N],
            yy: 0.0,
        }
    }
}

impl<const N: usize> Normal<N> {
    /// Adds one weighted row `x` with target `y`.
    #[inline(always)]
    pub fn add(&mut self, x: &[f64; N], y: f64, w: f64) {
        for a in 0..N {
            let wa = w * x[a];
            self.r[a] += wa * y;
            for b in a..N {
                self.g[a][b] += wa * x[b];
            }
        }
        self.yy += w * y * y;
    }

    /// Sums two partial accumulations (used by the parallel reduction).
    pub fn merge(mut self, o: &Self) -> Self {
        for a in 0..N {
            self.r[a] += o.r[a];
            for b in 0..N {
                self.g[a][b] += o.g[a][b];
            }
        }
        self.yy += o.yy;
        self
    }

    fn sym(&self, a: usize, b: usize) -> f64 {
        if a <= b {
            self.g[a][b]
        } else {
            self.g[b][a]
        }
    }

    /// The residual `yᵀWy − 2cᵀr + cᵀGc` for coefficients `c` (clamped at 0 against rounding).
    pub fn residual(&self, c: &[f64; N]) -> f64 {
        let mut s = self.yy;
        for a in 0..N {
            s -= 2.0 * c[a] * self.r[a];
            for b in 0..N {
                s += c[a] * self.sym(a, b) * c[b];
            }
        }
        s.max(0.0)
    }

    /// The exact non-negative least-squares solution and its residual.
    ///
    /// A column with no weight (all zeros) gets coefficient 0. Subsets whose Gram block is
    /// numerically singular are skipped; the empty set (all zero) is always feasible.
    pub fn solve_nonneg(&self) -> ([f64; N], f64) {
        let mut best = ([0.0; N], self.yy.max(0.0));
        let scale = (0..N).map(|a| self.g[a][a]).fold(0.0f64, f64::max);
        if scale <= 0.0 || !scale.is_finite() {
            return best;
        }
        for mask in 1u32..(1u32 << N) {
            let idx: Vec<usize> = (0..N).filter(|&a| mask & (1 << a) != 0).collect();
            let k = idx.len();
            // Small dense solve by Gaussian elimination with partial pivoting.
            let mut m = [[0.0f64; 4]; 3];
            for (p, &a) in idx.iter().enumerate() {
                for (q, &b) in idx.iter().enumerate() {
                    m[p][q] = self.sym(a, b);
                }
                m[p][3] = self.r[a];
            }
            let mut ok = true;
            for col in 0..k {
                let piv = (col..k)
                    .max_by(|&x, &y| m[x][col].abs().total_cmp(&m[y][col].abs()))
                    .unwrap_or(col);
                if m[piv][col].abs() <= 1e-13 * scale {
                    ok = false;
                    break;
                }
                m.swap(col, piv);
                for row in 0..k {
                    if row != col {
                        let f = m[row][col] / m[col][col];
                        for c in col..4 {
                            m[row][c] -= f * m[col][c];
                        }
                    }
                }
            }
            if !ok {
                continue;
            }
            let mut c = [0.0; N];
            let mut feasible = true;
            for (p, &a) in idx.iter().enumerate() {
                let v = m[p][3] / m[p][p];
                if !v.is_finite() || v < 0.0 {
                    feasible = false;
                }
                c[a] = v;
            }
            if !feasible {
                continue;
            }
            let res = self.residual(&c);
            if res < best.1 {
                best = (c, res);
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_exact_nonnegative_solution() {
        let mut n = Normal::<3>::default();
        for k in 0..50 {
            let t = k as f64 / 49.0;
            let x = [1.0, t, t * t];
            n.add(&x, 0.5 + 2.0 * t * t, 1.0 + t);
        }
        let (c, r) = n.solve_nonneg();
        assert!((c[0] - 0.5).abs() < 1e-9 && c[1].abs() < 1e-9 && (c[2] - 2.0).abs() < 1e-9);
        assert!(r < 1e-12);
    }

    #[test]
    fn negative_unconstrained_coefficient_is_clamped() {
        // y = 1 - t: the unconstrained fit on [1, t] has a negative slope; NNLS must set it to 0
        // and fit the mean with the constant.
        let mut n = Normal::<2>::default();
        for k in 0..11 {
            let t = k as f64 / 10.0;
            n.add(&[1.0, t], 1.0 - t, 1.0);
        }
        let (c, _) = n.solve_nonneg();
        assert_eq!(c[1], 0.0);
        assert!((c[0] - 0.5).abs() < 1e-12);
    }

    #[test]
    fn zero_columns_are_harmless() {
        let mut n = Normal::<3>::default();
        n.add(&[0.0, 0.0, 0.0], 1.0, 1.0);
        let (c, r) = n.solve_nonneg();
        assert_eq!(c, [0.0; 3]);
        assert_eq!(r, 1.0);
    }
}
