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
    check(supply, demand, cost)?;
    let sa: f64 = supply.iter().sum();
    let sb: f64 = demand.iter().sum();
    if sa <= 0.0 || sb <= 0.0 {
        return Err(TransportError::Empty);
    }
    let (n, m) = (supply.len(), demand.len());
    let mut r = Residual::new(
        supply.iter().map(|a| a / sa).collect(),
        demand.iter().map(|b| b / sb).collect(),
        cost,
    );
    let mut guard = 0usize;
    while r.supply_left() > EPS && r.rem_b.iter().any(|&b| b > EPS) {
        guard += 1;
        if guard > 4 * (n + m) * (n + m) + 16 {
            // Cannot happen with exact arithmetic; with rounding it bounds the loop.
            break;
        }
        r.shortest_paths();
        if !r.dist[r.t_node()].is_finite() {
            break;
        }
        r.update_potentials();
        let bottleneck = r.bottleneck();
        if !(bottleneck.is_finite() && bottleneck > 0.0) {
            break;
        }
        r.augment(bottleneck);
    }
    Ok(r.plan())
}

/// Masses below this are rounding residue, not mass to move.
const EPS: f64 = 1e-13;

/// Sizes match, and every mass and cost is finite and non-negative.
fn check(supply: &[f64], demand: &[f64], cost: &[f64]) -> Result<(), TransportError> {
    let (n, m) = (supply.len(), demand.len());
    if cost.len() != n * m {
        return Err(TransportError::CostShape {
            n,
            m,
            got: cost.len(),
        });
    }
    for (side, masses) in [("supply", supply), ("demand", demand)] {
        if let Some((index, &value)) = masses
            .iter()
            .enumerate()
            .find(|(_, v)| !(v.is_finite() && **v >= 0.0))
        {
            return Err(TransportError::BadMass { side, index, value });
        }
    }
    if let Some((k, &value)) = cost
        .iter()
        .enumerate()
        .find(|(_, v)| !(v.is_finite() && **v >= 0.0))
    {
        return Err(TransportError::BadCost {
            i: k / m.max(1),
            j: k % m.max(1),
            value,
        });
    }
    Ok(())
}

/// The residual network of successive shortest paths and its search state.
///
/// Node layout: `0..n` sources, `n..n+m` sinks, `n+m` the super source S, `n+m+1` the super
/// sink T. Arcs are generated on the fly: S to every source with supply left, every source to
/// every sink (cost `c_ij`), a sink back to a source where flow can be cancelled (cost
/// `-c_ij`), and every sink with demand left to T.
struct Residual<'a> {
    n: usize,
    m: usize,
    cost: &'a [f64],
    rem_a: Vec<f64>,
    rem_b: Vec<f64>,
    flow: Vec<f64>,
    pot: Vec<f64>,
    dist: Vec<f64>,
    done: Vec<bool>,
    prev: Vec<usize>,
}

impl<'a> Residual<'a> {
    fn new(rem_a: Vec<f64>, rem_b: Vec<f64>, cost: &'a [f64]) -> Self {
        let (n, m) = (rem_a.len(), rem_b.len());
        let v_count = n + m + 2;
        Residual {
            n,
            m,
            cost,
            rem_a,
            rem_b,
            flow: vec![0.0f64; n * m],
            pot: vec![0.0f64; v_count],
            dist: vec![f64::INFINITY; v_count],
            done: vec![false; v_count],
            prev: vec![usize::MAX; v_count],
        }
    }

    fn s_node(&self) -> usize {
        self.n + self.m
    }

    fn t_node(&self) -> usize {
        self.n + self.m + 1
    }

    fn supply_left(&self) -> f64 {
        self.rem_a.iter().filter(|&&x| x > EPS).sum::<f64>()
    }

    /// Dijkstra from S on reduced costs (dense: the unsettled node of least distance is found
    /// by a scan, arcs are generated from the cost matrix).
    fn shortest_paths(&mut self) {
        let (n, m) = (self.n, self.m);
        let (s_node, t_node) = (self.s_node(), self.t_node());
        self.dist.iter_mut().for_each(|d| *d = f64::INFINITY);
        self.done.iter_mut().for_each(|d| *d = false);
        self.prev.iter_mut().for_each(|p| *p = usize::MAX);
        self.dist[s_node] = 0.0;
        loop {
            let mut u = usize::MAX;
            let mut best = f64::INFINITY;
            for (v, (&d, &fin)) in self.dist.iter().zip(self.done.iter()).enumerate() {
                if !fin && d < best {
                    best = d;
                    u = v;
                }
            }
            if u == usize::MAX {
                break;
            }
            self.done[u] = true;
            if u == t_node {
                // The path to T is final once T is settled: the rest of the search would
                // only settle nodes farther than T (their potentials step by dist(T)).
                break;
            }
            let du = self.dist[u];
            let (pot, dist, prev, done) = (&self.pot, &mut self.dist, &mut self.prev, &self.done);
            let mut relax = |v: usize, c: f64| {
                // Reduced costs are >= 0 up to rounding; clamp so Dijkstra stays valid.
                let rc = (c + pot[u] - pot[v]).max(0.0);
                if du + rc < dist[v] {
                    dist[v] = du + rc;
                    prev[v] = u;
                }
            };
            if u == s_node {
                for (i, &ra) in self.rem_a.iter().enumerate() {
                    if ra > EPS && !done[i] {
                        relax(i, 0.0);
                    }
                }
            } else if u < n {
                let row = &self.cost[u * m..(u + 1) * m];
                for (j, &c) in row.iter().enumerate() {
                    if !done[n + j] {
                        relax(n + j, c);
                    }
                }
            } else if u < n + m {
                let j = u - n;
                for i in 0..n {
                    if self.flow[i * m + j] > EPS && !done[i] {
                        relax(i, -self.cost[i * m + j]);
                    }
                }
                if self.rem_b[j] > EPS && !done[t_node] {
                    relax(t_node, 0.0);
                }
            }
        }
    }

    /// Johnson potentials from the last search, so the next one sees non-negative costs:
    /// settled nodes step by their distance, the others (farther than T, or unreachable)
    /// by T's, so reduced costs stay non-negative on every residual arc.
    fn update_potentials(&mut self) {
        let dt = self.dist[self.t_node()];
        for ((p, &d), &settled) in self.pot.iter_mut().zip(&self.dist).zip(&self.done) {
            *p += if settled { d } else { dt };
        }
    }

    /// The most mass the path S -> T found by the last search can carry.
    fn bottleneck(&self) -> f64 {
        let (n, m) = (self.n, self.m);
        let s_node = self.s_node();
        let mut bottleneck = f64::INFINITY;
        let mut v = self.t_node();
        while v != s_node {
            let u = self.prev[v];
            if u == s_node {
                bottleneck = bottleneck.min(self.rem_a[v]);
            } else if v == self.t_node() {
                bottleneck = bottleneck.min(self.rem_b[u - n]);
            } else if u >= n && v < n {
                // Reverse arc sink -> source: cancel flow.
                bottleneck = bottleneck.min(self.flow[v * m + (u - n)]);
            }
            v = u;
        }
        bottleneck
    }

    /// Moves `amount` along the path of the last search.
    fn augment(&mut self, amount: f64) {
        let (n, m) = (self.n, self.m);
        let s_node = self.s_node();
        let mut v = self.t_node();
        while v != s_node {
            let u = self.prev[v];
            if u == s_node {
                self.rem_a[v] -= amount;
                if self.rem_a[v] <= EPS {
                    self.rem_a[v] = 0.0;
                }
            } else if v == self.t_node() {
                self.rem_b[u - n] -= amount;
                if self.rem_b[u - n] <= EPS {
                    self.rem_b[u - n] = 0.0;
                }
            } else if u < n {
                self.flow[u * m + (v - n)] += amount;
            } else {
                let k = v * m + (u - n);
                self.flow[k] -= amount;
                if self.flow[k] <= EPS {
                    self.flow[k] = 0.0;
                }
            }
            v = u;
        }
    }

    /// The non-zero flows and their cost. Rounding can leave a sliver (~1e-13) of unplaced
    /// mass; it is dropped.
    fn plan(self) -> Plan {
        let (n, m) = (self.n, self.m);
        let mut flows = Vec::new();
        let mut total = 0.0;
        for i in 0..n {
            for j in 0..m {
                let f = self.flow[i * m + j];
                if f > 0.0 {
                    total += f * self.cost[i * m + j];
                    flows.push((i, j, f));
                }
            }
        }
        Plan {
            n,
            m,
            flows,
            cost: total,
        }
    }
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
