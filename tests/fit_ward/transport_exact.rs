//! The transport solver against brute force: on small problems the optimum of a linear
//! program is attained at a vertex of the transportation polytope, and every vertex is a basic
//! solution on `n + m - 1` cells. Enumerating all such cell subsets, solving for the flows and
//! keeping the feasible ones gives the exact optimum to compare with.

use goniod::fit::ward::transport::{solve, Plan, TransportError};
use nalgebra::{DMatrix, DVector};

/// A deterministic pseudo-random stream (no extra dependencies).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64) / ((1u64 << 53) as f64)
    }
}

fn combinations(k: usize, n: usize) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    let mut cur = Vec::new();
    fn rec(start: usize, k: usize, n: usize, cur: &mut Vec<usize>, out: &mut Vec<Vec<usize>>) {
        if cur.len() == k {
            out.push(cur.clone());
            return;
        }
        for i in start..n {
            cur.push(i);
            rec(i + 1, k, n, cur, out);
            cur.pop();
        }
    }
    rec(0, k, n, &mut cur, &mut out);
    out
}

/// Minimum cost over all basic feasible solutions.
fn brute_force(a: &[f64], b: &[f64], c: &[f64]) -> f64 {
    let (n, m) = (a.len(), b.len());
    let sa: f64 = a.iter().sum();
    let sb: f64 = b.iter().sum();
    let k = n + m - 1;
    let mut best = f64::INFINITY;
    for cells in combinations(k, n * m) {
        // Constraints: n row sums and the first m - 1 column sums (the last is implied).
        let mut mat = DMatrix::<f64>::zeros(k, k);
        let mut rhs = DVector::<f64>::zeros(k);
        for i in 0..n {
            rhs[i] = a[i] / sa;
        }
        for j in 0..m - 1 {
            rhs[n + j] = b[j] / sb;
        }
        for (col, &cell) in cells.iter().enumerate() {
            let (i, j) = (cell / m, cell % m);
            mat[(i, col)] = 1.0;
            if j < m - 1 {
                mat[(n + j, col)] = 1.0;
            }
        }
        let lu = mat.lu();
        if lu.determinant().abs() < 1e-12 {
            continue;
        }
        let Some(x) = lu.solve(&rhs) else { continue };
        if x.iter().any(|&v| v < -1e-12) {
            continue;
        }
        let cost: f64 = cells
            .iter()
            .zip(x.iter())
            .map(|(&cell, &v)| v * c[cell])
            .sum();
        best = best.min(cost);
    }
    best
}

fn check_conservation(p: &Plan, a: &[f64], b: &[f64]) {
    let sa: f64 = a.iter().sum();
    let sb: f64 = b.iter().sum();
    for (i, &x) in a.iter().enumerate() {
        assert!((p.row_sum(i) - x / sa).abs() < 1e-12, "row {i}");
    }
    for (j, &x) in b.iter().enumerate() {
        assert!((p.col_sum(j) - x / sb).abs() < 1e-12, "col {j}");
    }
    assert!(p.flows.iter().all(|f| f.2 > 0.0));
    assert!(
        p.flows.len() < a.len() + b.len(),
        "not basic: {} flows",
        p.flows.len()
    );
}

#[test]
fn optimal_against_vertex_enumeration() {
    let mut rng = Rng(7);
    for &(n, m) in &[(2, 2), (2, 3), (3, 2), (3, 3), (3, 4), (4, 3)] {
        for _ in 0..40 {
            let a: Vec<f64> = (0..n).map(|_| 0.05 + rng.next()).collect();
            let b: Vec<f64> = (0..m).map(|_| 0.05 + rng.next()).collect();
            let c: Vec<f64> = (0..n * m).map(|_| rng.next() * 3.0).collect();
            let p = solve(&a, &b, &c).unwrap();
            let bf = brute_force(&a, &b, &c);
            assert!(
                (p.cost - bf).abs() < 1e-9,
                "{n}x{m}: solver {} brute {}",
                p.cost,
                bf
            );
            check_conservation(&p, &a, &b);
        }
    }
}

#[test]
fn optimal_on_rational_grid_2x3() {
    // Exhaustive search over a grid of flows: x11, x12 free (in steps of 1/60), rest implied.
    let a = [0.5, 0.5];
    let b = [0.2, 0.3, 0.5];
    let c = [1.0, 4.0, 2.0, 3.0, 0.5, 2.5];
    let p = solve(&a, &b, &c).unwrap();
    let mut best = f64::INFINITY;
    for i in 0..=60 {
        for j in 0..=60 {
            let x11 = i as f64 / 60.0;
            let x12 = j as f64 / 60.0;
            let x13 = a[0] - x11 - x12;
            let (x21, x22) = (b[0] - x11, b[1] - x12);
            let x23 = b[2] - x13;
            if [x13, x21, x22, x23].iter().any(|&v| v < -1e-12) {
                continue;
            }
            let cost = x11 * c[0] + x12 * c[1] + x13 * c[2] + x21 * c[3] + x22 * c[4] + x23 * c[5];
            best = best.min(cost);
        }
    }
    assert!((p.cost - best).abs() < 1e-12, "{} vs {}", p.cost, best);
}

#[test]
fn degenerate_inputs() {
    // Zero masses on both sides get no flow.
    let p = solve(
        &[0.0, 1.0, 0.0],
        &[2.0, 0.0],
        &[1.0, 1.0, 0.5, 0.1, 2.0, 2.0],
    )
    .unwrap();
    assert_eq!(p.flows, vec![(1, 0, 1.0)]);
    // A single lobe on one side spreads to all the other side's lobes.
    let p = solve(&[3.0], &[1.0, 1.0, 2.0], &[0.1, 0.2, 0.3]).unwrap();
    assert_eq!(p.flows.len(), 3);
    check_conservation(&p, &[3.0], &[1.0, 1.0, 2.0]);
    // Equal costs: any plan is optimal; it must still be feasible and deterministic.
    let a = [1.0, 2.0, 3.0];
    let b = [3.0, 2.0, 1.0];
    let c = [1.0; 9];
    let p1 = solve(&a, &b, &c).unwrap();
    let p2 = solve(&a, &b, &c).unwrap();
    assert_eq!(p1, p2);
    assert!((p1.cost - 1.0).abs() < 1e-12);
    check_conservation(&p1, &a, &b);
    // All zero: a clear error.
    assert_eq!(solve(&[0.0], &[0.0], &[1.0]), Err(TransportError::Empty));
    // Tiny and huge masses together.
    let a = [1e-12, 1.0, 1e6];
    let b = [1e6, 1.0];
    let p = solve(&a, &b, &[0.0, 1.0, 1.0, 0.0, 0.5, 0.5]).unwrap();
    check_conservation(&p, &a, &b);
}

#[test]
fn larger_random_problems_conserve_mass_and_beat_greedy() {
    let mut rng = Rng(99);
    for _ in 0..5 {
        let (n, m) = (60, 45);
        let a: Vec<f64> = (0..n).map(|_| rng.next()).collect();
        let b: Vec<f64> = (0..m).map(|_| rng.next()).collect();
        let c: Vec<f64> = (0..n * m).map(|_| rng.next()).collect();
        let p = solve(&a, &b, &c).unwrap();
        check_conservation(&p, &a, &b);
        // Greedy (cheapest cell first) is feasible, so never better than the optimum.
        let sa: f64 = a.iter().sum();
        let sb: f64 = b.iter().sum();
        let mut ra: Vec<f64> = a.iter().map(|x| x / sa).collect();
        let mut rb: Vec<f64> = b.iter().map(|x| x / sb).collect();
        let mut cells: Vec<usize> = (0..n * m).collect();
        cells.sort_by(|&x, &y| c[x].total_cmp(&c[y]));
        let mut greedy = 0.0;
        for k in cells {
            let (i, j) = (k / m, k % m);
            let f = ra[i].min(rb[j]);
            if f > 0.0 {
                greedy += f * c[k];
                ra[i] -= f;
                rb[j] -= f;
            }
        }
        assert!(p.cost <= greedy + 1e-12, "{} > greedy {}", p.cost, greedy);
        // Dual check: potentials from the basic cells certify optimality (u_i + v_j <= c_ij).
        let mut u = vec![f64::NAN; n];
        let mut v = vec![f64::NAN; m];
        u[p.flows[0].0] = 0.0;
        for _ in 0..(n + m) {
            for &(i, j, _) in &p.flows {
                if !u[i].is_nan() && v[j].is_nan() {
                    v[j] = c[i * m + j] - u[i];
                } else if u[i].is_nan() && !v[j].is_nan() {
                    u[i] = c[i * m + j] - v[j];
                }
            }
        }
        if u.iter().chain(v.iter()).all(|x| !x.is_nan()) {
            for i in 0..n {
                for j in 0..m {
                    assert!(
                        u[i] + v[j] <= c[i * m + j] + 1e-9,
                        "dual infeasible at {i},{j}"
                    );
                }
            }
        }
    }
}
