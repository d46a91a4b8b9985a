//! Exact solution of the transportation problem between two lobe sets.
//!
//! Ward et al. interpolate between two incident directions by moving each lobe's mass along
//! an optimal transport plan. The plan must be the true optimum: a greedy plan crosses flows
//! and makes interpolated peaks split and wander. This module solves the (balanced,
//! uncapacitated) transportation problem exactly with successive shortest paths on the
//! residual network, using Johnson potentials so every shortest-path search is a Dijkstra on
//! non-negative reduced costs. Each augmentation saturates a supply, a demand or a reverse
//! arc, so the number of augmentations is small (about `n + m` in practice) and the result is
//! a basic optimal solution with at most `n + m - 1` non-zero flows.
//!
//! The graph is dense and bipartite, so the Dijkstra is the simple O(V^2) array version with
//! arcs generated on the fly from the cost matrix: nothing but the `n x m` flow matrix is
//! allocated.

use thiserror::Error;

/// Why a transport problem could not be solved.
#[derive(Debug, Error, PartialEq)]
pub enum TransportError {
    #[error("transport problem has no supply or no demand (all masses zero)")]
    Empty,
    #[error("cost matrix is {got} values, expected {n} x {m} = {}", n * m)]
    CostShape { n: usize, m: usize, got: usize },
    #[error("mass {index} on the {side} side is {value}: masses must be finite and >= 0")]
    BadMass {
        side: &'static str,
        index: usize,
        value: f64,
    },
    #[error("cost ({i}, {j}) is {value}: costs must be finite and >= 0")]
    BadCost { i: usize, j: usize, value: f64 },
}

/// An optimal plan: the non-zero flows `(i, j, mass)` in row-major order, plus its cost.
///
/// Masses are fractions of the total: the supplies and demands are normalised to sum to one
/// each, so a plan between lobe sets of different total volume is still balanced.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// Number of sources (rows).
    pub n: usize,
    /// Number of sinks (columns).
    pub m: usize,
    /// Non-zero flows, row-major.
    pub flows: Vec<(usize, usize, f64)>,
    /// Total cost `sum flow * cost` of the normalised problem.
    pub cost: f64,
}

impl Plan {
    /// Mass leaving source `i` (for checks and reports).
    pub fn row_sum(&self, i: usize) -> f64 {
        self.flows.iter().filter(|f| f.0 == i).map(|f| f.2).sum()
    }
    /// Mass arriving at sink `j`.
    pub fn col_sum(&self, j: usize) -> f64 {
        self.flows.iter().filter(|f| f.1 == j).map(|f| f.2).sum()
    }
}

/// Solves `min sum c_ij x_ij` subject to `sum_j x_ij = a_i`, `sum_i x_ij = b_j`, `x >= 0`,
/// with `a` and `b` normalised to sum to one. `cost` is row-major `n x m`.
///
/// Zero-mass sources and sinks are allowed (they get no flow). Equal costs are fine: any
/// optimum is returned, deterministically for given inputs.
pub fn solve(supply: &[f64], demand: &[f64], cost: &[f64]) -> Result<Plan, TransportError> {
    let (n, m) = (supply.len(), demand.len());
    if cost.len() != n * m {
        return Err(TransportError::CostShape {
            n,
            m,
            got: cost.len(),
        });
    }
    for (index, &value) in supply.iter().enumerate() {
        if !(value.is_finite() && value >= 0.0) {
            return Err(TransportError::BadMass {
                side: "supply",
                index,
                value,
            });
        }
    }
    for (index, &value) in demand.iter().enumerate() {
        if !(value.is_finite() && value >= 0.0) {
            return Err(TransportError::BadMass {
                side: "demand",
                index,
                value,
            });
        }
    }
    for (k, &value) in cost.iter().enumerate() {
        if !(value.is_finite() && value >= 0.0) {
            return Err(TransportError::BadCost {
                i: k / m.max(1),
                j: k % m.max(1),
                value,
            });
        }
    }
    let sa: f64 = supply.iter().sum();
    let sb: f64 = demand.iter().sum();
    if sa <= 0.0 || sb <= 0.0 {
        return Err(TransportError::Empty);
    }
    let mut rem_a: Vec<f64> = supply.iter().map(|a| a / sa).collect();
    let mut rem_b: Vec<f64> = demand.iter().map(|b| b / sb).collect();
    // Masses below this are rounding residue, not mass to move.
    let eps = 1e-13;
    let mut flow = vec![0.0f64; n * m];

    // Node layout: 0..n sources, n..n+m sinks, n+m the super source S, n+m+1 the super sink T.
    let v_count = n + m + 2;
    let s_node = n + m;
    let t_node = n + m + 1;
    let mut pot = vec![0.0f64; v_count];
    let mut dist = vec![f64::INFINITY; v_count];
    let mut done = vec![false; v_count];
    let mut prev = vec![usize::MAX; v_count];

    let total_left = |ra: &[f64]| ra.iter().filter(|&&x| x > eps).sum::<f64>();
    let mut guard = 0usize;
    while total_left(&rem_a) > eps && rem_b.iter().any(|&b| b > eps) {
        guard += 1;
        if guard > 4 * (n + m) * (n + m) + 16 {
            // Cannot happen with exact arithmetic; with rounding it bounds the loop.
            break;
        }
        dist.iter_mut().for_each(|d| *d = f64::INFINITY);
        done.iter_mut().for_each(|d| *d = false);
        prev.iter_mut().for_each(|p| *p = usize::MAX);
        dist[s_node] = 0.0;
        loop {
            // Pick the unsettled node of least distance (dense Dijkstra).
            let mut u = usize::MAX;
            let mut best = f64::INFINITY;
            for (v, (&d, &fin)) in dist.iter().zip(done.iter()).enumerate() {
                if !fin && d < best {
                    best = d;
                    u = v;
                }
            }
            if u == usize::MAX {
                break;
            }
            done[u] = true;
            if u == t_node {
                // The path to T is final once T is settled: the rest of the search would
                // only settle nodes farther than T (their potentials step by dist(T)).
                break;
            }
            let du = dist[u];
            let relax = |v: usize, c: f64, dist: &mut [f64], prev: &mut [usize]| {
                // Reduced costs are >= 0 up to rounding; clamp so Dijkstra stays valid.
                let rc = (c + pot[u] - pot[v]).max(0.0);
                if du + rc < dist[v] {
                    dist[v] = du + rc;
                    prev[v] = u;
                }
            };
            if u == s_node {
                for (i, &ra) in rem_a.iter().enumerate() {
                    if ra > eps && !done[i] {
                        relax(i, 0.0, &mut dist, &mut prev);
                    }
                }
            } else if u < n {
                let row = &cost[u * m..(u + 1) * m];
                for (j, &c) in row.iter().enumerate() {
                    if !done[n + j] {
                        relax(n + j, c, &mut dist, &mut prev);
                    }
                }
            } else if u < n + m {
                let j = u - n;
                for i in 0..n {
                    if flow[i * m + j] > eps && !done[i] {
                        relax(i, -cost[i * m + j], &mut dist, &mut prev);
                    }
                }
                if rem_b[j] > eps && !done[t_node] {
                    relax(t_node, 0.0, &mut dist, &mut prev);
                }
            }
        }
        if !dist[t_node].is_finite() {
            break;
        }
        // Settled nodes by their distance, the others (farther than T, or unreachable) by
        // T's: reduced costs stay non-negative on every residual arc.
        for v in 0..v_count {
            if done[v] {
                pot[v] += dist[v];
            } else {
                pot[v] += dist[t_node];
            }
        }
        // Walk the path back from T and find the bottleneck.
        let mut bottleneck = f64::INFINITY;
        let mut v = t_node;
        while v != s_node {
            let u = prev[v];
            if u == s_node {
                bottleneck = bottleneck.min(rem_a[v]);
            } else if v == t_node {
                bottleneck = bottleneck.min(rem_b[u - n]);
            } else if u >= n && v < n {
                // Reverse arc sink -> source: cancel flow.
                bottleneck = bottleneck.min(flow[v * m + (u - n)]);
            }
            v = u;
        }
        if !(bottleneck.is_finite() && bottleneck > 0.0) {
            break;
        }
        let mut v = t_node;
        while v != s_node {
            let u = prev[v];
            if u == s_node {
                rem_a[v] -= bottleneck;
                if rem_a[v] <= eps {
                    rem_a[v] = 0.0;
                }
            } else if v == t_node {
                rem_b[u - n] -= bottleneck;
                if rem_b[u - n] <= eps {
                    rem_b[u - n] = 0.0;
                }
            } else if u < n {
                flow[u * m + (v - n)] += bottleneck;
            } else {
                let k = v * m + (u - n);
                flow[k] -= bottleneck;
                if flow[k] <= eps {
                    flow[k] = 0.0;
                }
            }
            v = u;
        }
    }
    // Rounding can leave a sliver (~1e-13) of unplaced mass; it is dropped.
    let mut flows = Vec::new();
    let mut total = 0.0;
    for i in 0..n {
        for j in 0..m {
            let f = flow[i * m + j];
            if f > 0.0 {
                total += f * cost[i * m + j];
                flows.push((i, j, f));
            }
        }
    }
    Ok(Plan {
        n,
        m,
        flows,
        cost: total,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_to_one_is_identity() {
        let p = solve(&[1.0], &[3.0], &[0.7]).unwrap();
        assert_eq!(p.flows, vec![(0, 0, 1.0)]);
        assert!((p.cost - 0.7).abs() < 1e-15);
    }

    #[test]
    fn diagonal_is_preferred() {
        let c = [0.0, 1.0, 1.0, 0.0];
        let p = solve(&[1.0, 1.0], &[1.0, 1.0], &c).unwrap();
        assert!(p.cost.abs() < 1e-15);
        assert_eq!(p.flows.len(), 2);
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert_eq!(solve(&[0.0], &[1.0], &[1.0]), Err(TransportError::Empty));
        assert!(matches!(
            solve(&[1.0], &[1.0], &[1.0, 2.0]),
            Err(TransportError::CostShape { .. })
        ));
        assert!(matches!(
            solve(&[f64::NAN], &[1.0], &[1.0]),
            Err(TransportError::BadMass { .. })
        ));
        assert!(matches!(
            solve(&[1.0], &[1.0], &[-1.0]),
            Err(TransportError::BadCost { .. })
        ));
    }
}
