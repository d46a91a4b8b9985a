//! RADIANCE tensor trees (rank 3 and rank 4): representation, lookup, text form and a builder.
//!
//! A tree covers the unit hypercube `[0,1)^rank` of Shirley-Chiu square coordinates
//! (REFERENCE §5):
//!
//! * **rank 3** (isotropic): dimension 0 is `0.5 − 0.5 sin(theta_i)` (only its lower half is
//!   used; the upper half is stored as zeros), dimensions 1-2 are the square of the outgoing
//!   vector rotated about Z by `−atan2(−i_y, −i_x)`, so the reversed incident vector points
//!   along +X.
//! * **rank 4**: `(in_x, in_y, out_x, out_y)`, the incident vector reversed before mapping.
//!
//! A branch has `2^rank` children; child `n = Σ b_i 2^i` holds the upper half of dimension `i`
//! when `b_i = 1` (dimension 0 least significant). A leaf holds a grid of `2^(k·rank)` values,
//! row-major with dimension 0 **slowest**. The two orders are opposite, which is why both are
//! tested below. Lookup takes the leaf value as it is (no interpolation), as RADIANCE does.
//!
//! One tree is one component; [`crate::formats::xml::XmlBsdf`] picks the tree for a pair of
//! directions and applies reciprocity where a transmission block is missing.
//!
//! The parts: `text` (the nested `{ ... }` text form, read and written), `build` (the
//! builder: options, pruning, boxes of the grid), `sampling` (what a cell's value is under
//! each [`Sampling`]).

mod build;
mod sampling;
mod text;

pub use build::{Prune, Sampling, TreeOptions};
pub use text::write_f32;

use super::geom::{Component, Dir};
use super::shirley_chiu::{disk_to_square, square_to_dir_on, square_to_disk};
use rayon::prelude::*;
use std::f64::consts::PI;

/// Why a tree could not be read or built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TreeError {
    /// The text form is malformed; `line` counts from the first line of the text given.
    #[error("tensor tree, line {line}: {msg}")]
    Syntax { line: usize, msg: String },
    #[error("tensor tree: rank {0} is not 3 or 4")]
    Rank(usize),
    #[error("tensor tree: resolution 2^{0} is outside 2^1..=2^10")]
    Resolution(u32),
    #[error("tensor tree: pruning setting {0} is out of range")]
    Prune(String),
    #[error(
        "tensor tree: the function gave {value} for incident {incident:?}, outgoing {outgoing:?}"
    )]
    NonFinite {
        value: f64,
        incident: Dir,
        outgoing: Dir,
    },
    #[error("tensor tree: {0}")]
    Structure(String),
}

/// A node of a tensor tree.
#[derive(Clone, Debug, PartialEq)]
pub enum Node {
    /// A grid of `2^(log2 · rank)` values, row-major with dimension 0 slowest.
    Leaf { log2: u8, values: Vec<f32> },
    /// `2^rank` children; child `n` covers the upper half of dimension `i` where bit `i` is set.
    Branch(Vec<Node>),
}

impl Node {
    fn constant(v: f32) -> Node {
        Node::Leaf {
            log2: 0,
            values: vec![v],
        }
    }
}

/// A tensor tree for one BSDF component. Values are BSDFs in 1/sr.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorTree {
    rank: usize,
    root: Node,
}

/// Largest leaf grid accepted when reading (2^10 per dimension for rank 3, 2^7 for rank 4 keeps
/// a single leaf under ~2^30 values; deeper is certainly an error).
const MAX_LEAF_LOG2_TOTAL: u32 = 30;
/// Deepest nesting accepted when reading (a 2^16 grid is far beyond any real file).
const MAX_DEPTH: usize = 16;

impl TensorTree {
    /// Wraps a root node after checking the structure (child counts, leaf sizes, finite
    /// values).
    pub fn new(rank: usize, root: Node) -> Result<TensorTree, TreeError> {
        if rank != 3 && rank != 4 {
            return Err(TreeError::Rank(rank));
        }
        fn check(n: &Node, rank: usize, depth: usize) -> Result<(), TreeError> {
            if depth > MAX_DEPTH {
                return Err(TreeError::Structure("nesting too deep".into()));
            }
            match n {
                Node::Leaf { log2, values } => {
                    let want = 1usize
                        .checked_shl(*log2 as u32 * rank as u32)
                        .filter(|_| (*log2 as u32 * rank as u32) <= MAX_LEAF_LOG2_TOTAL)
                        .ok_or_else(|| TreeError::Structure("leaf grid too large".into()))?;
                    if values.len() != want {
                        return Err(TreeError::Structure(format!(
                            "leaf of 2^{log2} per dimension holds {} values, not {want}",
                            values.len()
                        )));
                    }
                    if values.iter().any(|v| !v.is_finite()) {
                        return Err(TreeError::Structure("non-finite value".into()));
                    }
                    Ok(())
                }
                Node::Branch(ch) => {
                    if ch.len() != 1 << rank {
                        return Err(TreeError::Structure(format!(
                            "branch has {} children, not {}",
                            ch.len(),
                            1 << rank
                        )));
                    }
                    ch.iter().try_for_each(|c| check(c, rank, depth + 1))
                }
            }
        }
        check(&root, rank, 0)?;
        Ok(TensorTree { rank, root })
    }

    /// A tree holding one value everywhere.
    pub fn constant(rank: usize, value: f32) -> Result<TensorTree, TreeError> {
        TensorTree::new(rank, Node::constant(value))
    }

    /// 3 (isotropic) or 4 (anisotropic).
    pub fn rank(&self) -> usize {
        self.rank
    }
    pub fn root(&self) -> &Node {
        &self.root
    }

    /// The hypercube position of a pair of directions (only the first `rank` entries are used).
    pub fn position(&self, incident: Dir, outgoing: Dir) -> [f64; 4] {
        let (ix, iy) = (incident.x(), incident.y());
        if self.rank == 3 {
            let rot = -(-iy).atan2(-ix);
            let ro = outgoing.rotated_z(rot);
            // At exact normal incidence 0.5 − 0.5·0 would fall into the unused upper half;
            // RADIANCE answers from the lower half there, so clamp just below 0.5.
            let p0 = (0.5 - 0.5 * (ix * ix + iy * iy).sqrt()).min(0.5 - 1e-12);
            let (a, b) = disk_to_square(ro.x(), ro.y());
            [p0, a, b, 0.0]
        } else {
            let (a, b) = disk_to_square(-ix, -iy);
            let (c, d) = disk_to_square(outgoing.x(), outgoing.y());
            [a, b, c, d]
        }
    }

    /// The value at hypercube position `pos` (entries beyond the rank are ignored).
    pub fn lookup(&self, pos: &[f64; 4]) -> f64 {
        let nd = self.rank;
        let mut p = [0.0f64; 4];
        for i in 0..nd {
            // NaN becomes 0 through clamp's max; keep positions inside [0, 1).
            p[i] = pos[i].clamp(0.0, 1.0 - 1e-15);
            if p[i].is_nan() {
                p[i] = 0.0;
            }
        }
        let mut node = &self.root;
        loop {
            match node {
                Node::Branch(ch) => {
                    let mut n = 0usize;
                    for i in (0..nd).rev() {
                        n <<= 1;
                        if p[i] >= 0.5 {
                            n += 1;
                            p[i] = 2.0 * p[i] - 1.0;
                        } else {
                            p[i] *= 2.0;
                        }
                    }
                    node = &ch[n];
                }
                Node::Leaf { log2, values } => {
                    let res = 1usize << *log2;
                    let mut idx = 0usize;
                    for &pi in p.iter().take(nd) {
                        idx = idx * res + ((pi * res as f64) as usize).min(res - 1);
                    }
                    return values[idx] as f64;
                }
            }
        }
    }

    /// The BSDF for a pair of directions (the caller picks the component's tree).
    pub fn eval(&self, incident: Dir, outgoing: Dir) -> f64 {
        self.lookup(&self.position(incident, outgoing))
    }

    /// Exact hemispherical integral for `incident`: the sum over the leaves of the outgoing
    /// slice at the incident position, each value times its share of pi.
    pub fn hemispherical(&self, incident: Dir) -> f64 {
        let pos = self.position(incident, incident);
        let fixed = if self.rank == 3 { 0b1 } else { 0b11 };
        PI * slice_sum(&self.root, self.rank, pos, fixed, 1.0)
    }

    /// The integral over incident directions of `f(i, outgoing) |cos theta_i|`: what the
    /// reverse transmission direction integrates to when this tree answers it by reciprocity.
    /// Exact for rank 4 (a slice over the incident dimensions); for rank 3, whose incident
    /// axis is a rotation, a 256 × 256 Shirley-Chiu sum.
    pub fn hemispherical_reverse(&self, outgoing: Dir, source_sign: f64) -> f64 {
        if self.rank == 4 {
            let (c, d) = disk_to_square(outgoing.x(), outgoing.y());
            PI * slice_sum(&self.root, 4, [0.0, 0.0, c, d], 0b1100, 1.0)
        } else {
            let n = 256;
            let inv = 1.0 / n as f64;
            let mut sum = 0.0;
            for a in 0..n {
                for b in 0..n {
                    let i = square_to_dir_on((a as f64 + 0.5) * inv, (b as f64 + 0.5) * inv, 1.0);
                    let i = Dir::from_unit(glam::DVec3::new(i.x(), i.y(), source_sign * i.z()));
                    sum += self.eval(i, outgoing);
                }
            }
            sum * PI * inv * inv
        }
    }

    /// Number of leaves and of stored values.
    pub fn size(&self) -> (usize, usize) {
        fn walk(n: &Node, acc: &mut (usize, usize)) {
            match n {
                Node::Leaf { values, .. } => {
                    acc.0 += 1;
                    acc.1 += values.len();
                }
                Node::Branch(ch) => ch.iter().for_each(|c| walk(c, acc)),
            }
        }
        let mut acc = (0, 0);
        walk(&self.root, &mut acc);
        acc
    }

    /// Smallest and largest stored value.
    pub fn value_range(&self) -> (f64, f64) {
        fn walk(n: &Node, acc: &mut (f64, f64)) {
            match n {
                Node::Leaf { values, .. } => {
                    for &v in values {
                        acc.0 = acc.0.min(v as f64);
                        acc.1 = acc.1.max(v as f64);
                    }
                }
                Node::Branch(ch) => ch.iter().for_each(|c| walk(c, acc)),
            }
        }
        let mut acc = (f64::INFINITY, f64::NEG_INFINITY);
        walk(&self.root, &mut acc);
        acc
    }
}

/// Sum over the leaves of the slice where the dimensions in `fixed` (a bit mask) are held at
/// `pos`, each value weighted by its share of the free dimensions' unit volume.
fn slice_sum(node: &Node, nd: usize, pos: [f64; 4], fixed: u32, area: f64) -> f64 {
    let mut p = pos;
    for x in p.iter_mut().take(nd) {
        *x = x.clamp(0.0, 1.0 - 1e-15);
    }
    match node {
        Node::Branch(ch) => {
            let mut fixed_bits = 0usize;
            let mut np = p;
            for i in 0..nd {
                if fixed & (1 << i) != 0 {
                    if p[i] >= 0.5 {
                        fixed_bits |= 1 << i;
                        np[i] = 2.0 * p[i] - 1.0;
                    } else {
                        np[i] = 2.0 * p[i];
                    }
                }
            }
            let free = nd as u32 - fixed.count_ones();
            let child_area = area / (1u32 << free) as f64;
            let mut sum = 0.0;
            for (n, c) in ch.iter().enumerate() {
                if n & fixed as usize == fixed_bits {
                    sum += slice_sum(c, nd, np, fixed, child_area);
                }
            }
            sum
        }
        Node::Leaf { log2, values } => {
            let res = 1usize << *log2;
            let free = nd as u32 - fixed.count_ones();
            let cell = area / (res as f64).powi(free as i32);
            // Fixed dimensions sit at the position's index; the free ones run over the grid.
            let mut idx = [0usize; 4];
            for i in 0..nd {
                if fixed & (1 << i) != 0 {
                    idx[i] = ((p[i] * res as f64) as usize).min(res - 1);
                }
            }
            let mut sum = 0.0;
            'cells: loop {
                let mut k = 0usize;
                for &x in idx.iter().take(nd) {
                    k = k * res + x;
                }
                sum += values[k] as f64;
                for i in (0..nd).rev() {
                    if fixed & (1 << i) != 0 {
                        continue;
                    }
                    idx[i] += 1;
                    if idx[i] < res {
                        continue 'cells;
                    }
                    idx[i] = 0;
                }
                break;
            }
            sum * cell
        }
    }
}

#[cfg(test)]
mod tests {
    use super::build::*;
    use super::text::*;
    use super::*;
    use crate::bsdf::geom::{Angles, Hemisphere, Side};

    fn leaf(vals: &[f32]) -> Node {
        let rank = 3;
        let log2 = (0..8).find(|k| 1 << (k * rank) == vals.len()).unwrap() as u8;
        Node::Leaf {
            log2,
            values: vals.to_vec(),
        }
    }

    #[test]
    fn child_order_is_dimension_0_least_significant() {
        // Children valued by their index: a point in the upper half of dimension 0 only
        // must land in child 1; upper half of dimension 2 only in child 4.
        let ch: Vec<Node> = (0..8).map(|k| leaf(&[k as f32])).collect();
        let t = TensorTree::new(3, Node::Branch(ch)).unwrap();
        assert_eq!(t.lookup(&[0.7, 0.2, 0.2, 0.0]), 1.0);
        assert_eq!(t.lookup(&[0.2, 0.7, 0.2, 0.0]), 2.0);
        assert_eq!(t.lookup(&[0.2, 0.2, 0.7, 0.0]), 4.0);
        assert_eq!(t.lookup(&[0.7, 0.7, 0.7, 0.0]), 7.0);
    }

    #[test]
    fn leaf_grid_is_dimension_0_slowest() {
        // A 2x2x2 leaf: index = (c0*2 + c1)*2 + c2, the opposite of the child order.
        let vals: Vec<f32> = (0..8).map(|k| k as f32).collect();
        let t = TensorTree::new(3, leaf(&vals)).unwrap();
        assert_eq!(t.lookup(&[0.7, 0.2, 0.2, 0.0]), 4.0);
        assert_eq!(t.lookup(&[0.2, 0.7, 0.2, 0.0]), 2.0);
        assert_eq!(t.lookup(&[0.2, 0.2, 0.7, 0.0]), 1.0);
        let text = "{ 0 1 2 3 4 5 6 7 }";
        let p = TensorTree::parse(text, 3).unwrap();
        assert_eq!(p, t);
    }

    #[test]
    fn parses_pruned_and_unpruned_and_round_trips() {
        let text = "{\n{ 1 }\n{ 0,0,0,0, 0,0,0,0 }\n{ 2 }\n{\t3 }\n{ 4 }\n{ 5 }\n{ 6 }\n{\n{ 7 } { 7 } { 7 } { 7 } { 7 } { 7 } { 7 } { 7 }\n}\n}\n";
        let t = TensorTree::parse(text, 3).unwrap();
        assert_eq!(t.size(), (15, 22));
        let again = TensorTree::parse(&t.to_text(), 3).unwrap();
        assert_eq!(again, t);
        for v in [0.17f32, 1e-5, 123456.7, 3.4e38, 1.2e-38, 0.1704696] {
            let mut s = String::new();
            write_f32(&mut s, v);
            assert_eq!(s.parse::<f32>().unwrap(), v, "{s}");
            assert!(s.len() <= 12, "{s}");
        }
    }

    #[test]
    fn malformed_text_is_an_error_with_a_line() {
        let bad = [
            ("", "empty"),
            ("{ 1 2 3 }", "holds 3 values"),
            ("{ 1 ", "ends inside"),
            ("{ 1 } }", "after the end"),
            ("{ { 1 } { 2 } }", "children"),
            ("{ 1 nan 2 3 4 5 6 7 }", "not a finite"),
            ("{ 1 x 2 3 4 5 6 7 }", "not a number"),
            ("{ -1 }", "negative"),
            ("{\n\n{ 1 }\n}", "children"),
        ];
        for (text, want) in bad {
            let e = TensorTree::parse(text, 3).unwrap_err().to_string();
            assert!(e.contains(want), "{text:?}: {e}");
        }
        let e = TensorTree::parse("{\n\n{ 1 }\n}", 3)
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 4"), "{e}");
        // Deep nesting is refused, not a stack overflow.
        let deep = "{".repeat(100_000);
        assert!(TensorTree::parse(&deep, 4).is_err());
    }

    #[test]
    fn rank3_position_puts_the_reversed_incident_on_plus_x() {
        let t = TensorTree::constant(3, 1.0).unwrap();
        let i = Angles::new(30.0, 90.0).dir(); // reversed points along -Y
                                               // The mirror direction (phi 270) rotated into the tree frame lies on +X.
        let o = Angles::new(30.0, 270.0).dir();
        let p = t.position(i, o);
        assert!((p[0] - (0.5 - 0.5 * 0.5)).abs() < 1e-12);
        let (x, y) = square_to_disk(p[1], p[2]);
        assert!((x - 0.5).abs() < 1e-9 && y.abs() < 1e-9, "{x} {y}");
    }

    #[test]
    fn built_tree_reproduces_a_smooth_function_and_integrates_exactly() {
        let c = Component::new(Side::Front, Hemisphere::Reflection);
        let f = |i: Dir, o: Dir| 0.1 + 0.5 * o.z().abs() * i.z().abs();
        for rank in [3, 4] {
            let opts = TreeOptions {
                log2_res: 4,
                supersample: true,
                prune: Prune::None,
            };
            let t = if rank == 3 {
                TensorTree::from_fn_rank3(c, &opts, f).unwrap()
            } else {
                TensorTree::from_fn_rank4(c, &opts, f).unwrap()
            };
            let i = Angles::new(20.0, 40.0).dir();
            let o = Angles::new(35.0, 200.0).dir();
            let v = t.eval(i, o);
            assert!(
                (v - f(i, o)).abs() < 0.06,
                "rank {rank}: {v} vs {}",
                f(i, o)
            );
            // Exact slice sum equals a dense midpoint sum of the lookups.
            let exact = t.hemispherical(i);
            let dense = crate::bsdf::shirley_chiu::integrate_hemisphere(
                i,
                Hemisphere::Reflection,
                256,
                |o| t.eval(i, o),
            );
            assert!(
                (exact - dense).abs() < 2e-3 * exact,
                "rank {rank}: {exact} {dense}"
            );
        }
    }

    #[test]
    fn reverse_integral_matches_a_dense_sum() {
        // What a missing back transmission integrates to, answered from the front block.
        let c = Component::new(Side::Front, Hemisphere::Transmission);
        let f = |i: Dir, o: Dir| {
            let d = i.reversed().angle_to(o);
            0.05 + 3.0 * (-(d * d) / 0.1).exp() * (1.0 + 0.4 * i.x())
        };
        let opts = TreeOptions {
            log2_res: 4,
            supersample: false,
            prune: Prune::None,
        };
        let q = Angles::new(150.0, 70.0).dir(); // the query's incident, on -Z
        for rank in [3, 4] {
            let t = if rank == 3 {
                TensorTree::from_fn_rank3(c, &opts, f).unwrap()
            } else {
                TensorTree::from_fn_rank4(c, &opts, f).unwrap()
            };
            let exact = t.hemispherical_reverse(q, 1.0);
            let n = 400;
            let mut dense = 0.0;
            for a in 0..n {
                for b in 0..n {
                    let i = square_to_dir_on(
                        (a as f64 + 0.5) / n as f64,
                        (b as f64 + 0.5) / n as f64,
                        1.0,
                    );
                    dense += t.eval(i, q);
                }
            }
            dense *= PI / (n * n) as f64;
            assert!(
                (exact - dense).abs() < 3e-3 * dense,
                "rank {rank}: {exact} {dense}"
            );
        }
    }

    #[test]
    fn pruning_keeps_means_and_shrinks() {
        let c = Component::new(Side::Front, Hemisphere::Transmission);
        let f = |i: Dir, o: Dir| {
            let d = i.reversed().angle_to(o);
            0.05 + 20.0 * (-(d * d) / 0.02).exp()
        };
        let base = TreeOptions {
            log2_res: 5,
            supersample: false,
            prune: Prune::None,
        };
        let full = TensorTree::from_fn_rank3(c, &base, f).unwrap();
        let pruned = TensorTree::from_fn_rank3(
            c,
            &TreeOptions {
                prune: Prune::Percentile(90.0),
                ..base
            },
            f,
        )
        .unwrap();
        let bounded = TensorTree::from_fn_rank3(
            c,
            &TreeOptions {
                prune: Prune::MaxError {
                    rel: 0.01,
                    abs: 1e-6,
                },
                ..base
            },
            f,
        )
        .unwrap();
        assert!(
            pruned.size().1 * 3 < full.size().1,
            "{:?} {:?}",
            pruned.size(),
            full.size()
        );
        assert!(bounded.size().1 < full.size().1);
        let i = Angles::new(30.0, 10.0).dir();
        for t in [&pruned, &bounded] {
            let (a, b) = (full.hemispherical(i), t.hemispherical(i));
            assert!((a - b).abs() < 1e-3 * a, "{a} {b}");
        }
        // Error bound holds cell by cell.
        let mut worst = 0.0f64;
        for k in 0..2000 {
            let o = square_to_dir_on(
                (k % 47) as f64 / 47.0 + 0.01,
                (k / 47) as f64 / 43.0 + 0.01,
                -1.0,
            );
            let (a, b) = (full.eval(i, o), bounded.eval(i, o));
            worst = worst.max((a - b).abs() / (a + 1e-6));
        }
        assert!(worst <= 0.0101, "{worst}");
    }

    #[test]
    fn steep_cells_hold_their_mean_under_cell_centre_sampling() {
        // Gaussian lobes 0.3 to 2 cell widths wide in a 2^4 transmission tree: every cell
        // that is super-sampled must hold the cell's mean over its outgoing extent (by a
        // 64 x 64 midpoint reference) within 2% of the peak cell's mean, and no worse than
        // the 4 x 4 midpoint rule the adaptive Gauss rule replaced (16 calls every time).
        let c = Component::new(Side::Front, Hemisphere::Transmission);
        let g = 4u32;
        let n = 1usize << g;
        let cell = (2.0 * std::f64::consts::PI).sqrt() / n as f64; // ~ one cell, radians
                                                                   // An incident cell centre near the normal (rank 4 indexes the reversed vector's
                                                                   // square position, and (sx, sy) -> (1 - sx, 1 - sy) is another cell centre).
        let inc = square_to_dir_on(0.53125, 0.46875, 1.0);
        for sigma_cells in [0.3, 0.5, 0.8, 2.0] {
            let s2 = (sigma_cells * cell).powi(2);
            let f = move |i: Dir, o: Dir| {
                let d = i.reversed().angle_to(o);
                0.01 + 10.0 * (-(d * d) / (2.0 * s2)).exp()
            };
            let opts = TreeOptions {
                log2_res: g,
                supersample: true,
                prune: Prune::None,
            };
            let t = TensorTree::from_fn_rank4(c, &opts, f).unwrap();
            let mean_of = |a: usize, b: usize, m: usize| {
                let mut sum = 0.0;
                for u in 0..m {
                    for v in 0..m {
                        let o = square_to_dir_on(
                            (a as f64 + (u as f64 + 0.5) / m as f64) / n as f64,
                            (b as f64 + (v as f64 + 0.5) / m as f64) / n as f64,
                            -1.0,
                        );
                        sum += f(inc, o);
                    }
                }
                sum / (m * m) as f64
            };
            let (mut worst, mut worst_mid4, mut steep, mut top) = (0.0f64, 0.0f64, 0, 0.0f64);
            let mut cells = Vec::new();
            for a in 0..n {
                for b in 0..n {
                    let o = square_to_dir_on(
                        (a as f64 + 0.5) / n as f64,
                        (b as f64 + 0.5) / n as f64,
                        -1.0,
                    );
                    let mean = mean_of(a, b, 64);
                    top = top.max(mean);
                    cells.push((a, b, mean, f(inc, o), t.eval(inc, o)));
                }
            }
            for (a, b, mean, centre, tree) in cells {
                if (tree - centre).abs() > 1e-6 * centre {
                    steep += 1;
                    worst = worst.max((tree - mean).abs() / top);
                    worst_mid4 = worst_mid4.max((mean_of(a, b, 4) - mean).abs() / top);
                }
            }
            assert!(steep > 0, "sigma {sigma_cells}: nothing super-sampled");
            assert!(
                worst < 0.02 && worst <= 1.1 * worst_mid4 + 1e-4,
                "sigma {sigma_cells} cells: {worst} of the peak (4 x 4 midpoints: {worst_mid4})"
            );
        }
    }

    #[test]
    fn boxes_and_the_second_pass_give_the_same_tree() {
        // The dense boxes and the re-evaluating second pass are an implementation detail:
        // one box, many boxes with a cache, and many boxes evaluated twice must agree.
        let c = Component::new(Side::Back, Hemisphere::Transmission);
        let f = |i: Dir, o: Dir| {
            let d = i.reversed().angle_to(o);
            0.02 + 5.0 * (-(d * d) / 0.05).exp() * (1.0 + 0.3 * o.x())
        };
        let opts = TreeOptions {
            log2_res: 3,
            supersample: true,
            prune: Prune::Percentile(60.0),
        };
        for (rank, sm) in [3, 4]
            .into_iter()
            .flat_map(|r| [(r, Sampling::CellCentres), (r, Sampling::Radiance)])
        {
            let one = TensorTree::build(rank, c, &opts, sm, &f, usize::MAX, usize::MAX).unwrap();
            let cached = TensorTree::build(rank, c, &opts, sm, &f, 16, usize::MAX).unwrap();
            let twice = TensorTree::build(rank, c, &opts, sm, &f, 16, 0).unwrap();
            assert_eq!(one, cached, "rank {rank} {sm:?}");
            assert_eq!(one, twice, "rank {rank} {sm:?}");
            assert!(matches!(one.root(), Node::Branch(_)));
        }
    }

    /// Cell centre positions of a rank-3 tree at 2^g cells per dimension.
    fn centre3(g: u32, k: usize, a: usize, b: usize) -> [f64; 4] {
        let n = (1usize << g) as f64;
        let c = |i: usize| (i as f64 + 0.5) / n;
        [c(k), c(a), c(b), 0.0]
    }

    #[test]
    fn radiance_sampling_evaluates_radiances_vectors() {
        // What `bsdf2ttree -t3 -g 3 -t -1 -f p.cal p` stored for `p = 10 + coordinate`
        // (4 significant digits): incident x, y, z per incident row, outgoing x along the
        // first outgoing row. The y offset zig-zags: -1/16 on even rows, +1/16 on odd ones.
        let c = Component::new(Side::Front, Hemisphere::Reflection);
        let opts = TreeOptions {
            log2_res: 3,
            supersample: true,
            prune: Prune::None,
        };
        let build = |f: fn(Dir, Dir) -> f64| {
            TensorTree::from_fn_sampled(3, c, &opts, Sampling::Radiance, move |i, o| 10.0 + f(i, o))
                .unwrap()
        };
        let (tx, ty, tz) = (
            build(|i, _| i.x()),
            build(|i, _| i.y()),
            build(|i, _| i.z()),
        );
        let radiance_x = [9.125, 9.375, 9.625, 9.875];
        let radiance_y = [9.938, 10.06, 9.938, 10.06];
        let radiance_z = [10.48, 10.78, 10.92, 10.99];
        for k in 0..4 {
            let p = centre3(3, k, 2, 5);
            for (t, want) in [
                (&tx, radiance_x[k]),
                (&ty, radiance_y[k]),
                (&tz, radiance_z[k]),
            ] {
                assert!(
                    (t.lookup(&p) - want).abs() <= 5e-3,
                    "row {k}: {}",
                    t.lookup(&p)
                );
            }
        }
        let tox = build(|_, o| o.x());
        let radiance_ox = [9.381, 9.259, 9.174, 9.131, 9.131, 9.174, 9.259, 9.381];
        for (b, want) in radiance_ox.iter().enumerate() {
            let v = tox.lookup(&centre3(3, 1, 0, b));
            assert!((v - want).abs() <= 5e-3, "outgoing (0, {b}): {v}");
        }
        // goniod's own sampling stays in the plane.
        let plain = TensorTree::from_fn_rank3(c, &opts, |i, _| 10.0 + i.y()).unwrap();
        assert_eq!(plain.lookup(&centre3(3, 0, 2, 5)), 10.0);
    }

    #[test]
    fn radiance_steepness_is_35_percent_of_the_pair_mean_in_scan_order() {
        // One outgoing cell (6, 3) of 8 raised by a factor x; a ripple inside every cell
        // shows which cells were averaged. RADIANCE flags the cell and its 4 neighbours when
        // x > 1.175/0.825 (between 1.4235 and 1.4250 in bsdf2ttree), none below.
        let c = Component::new(Side::Front, Hemisphere::Reflection);
        let opts = |supersample| TreeOptions {
            log2_res: 3,
            supersample,
            prune: Prune::None,
        };
        let f = |x: f64| {
            move |_: Dir, o: Dir| {
                let (sx, sy) = crate::bsdf::shirley_chiu::dir_to_square(o);
                let raised = (sx * 8.0).floor() == 6.0 && (sy * 8.0).floor() == 3.0;
                let fr = sx * 8.0 - (sx * 8.0).floor();
                let base = if raised { x } else { 1.0 };
                base * (1.0 + 0.2 * fr.powi(3))
            }
        };
        for (x, want) in [(1.4235, 0), (1.4250, 5)] {
            let t =
                TensorTree::from_fn_sampled(3, c, &opts(true), Sampling::Radiance, f(x)).unwrap();
            let centre =
                TensorTree::from_fn_sampled(3, c, &opts(false), Sampling::Radiance, f(x)).unwrap();
            let mut averaged = Vec::new();
            for a in 0..8 {
                for b in 0..8 {
                    let p = centre3(3, 2, a, b);
                    if t.lookup(&p) != centre.lookup(&p) {
                        averaged.push((a, b));
                    }
                }
            }
            assert_eq!(averaged.len(), want, "x {x}: {averaged:?}");
            if want > 0 {
                assert_eq!(averaged, [(5, 3), (6, 2), (6, 3), (6, 4), (7, 3)]);
                // The ripple's mean 1 + 0.2/4 replaces its centre value 1 + 0.2/8.
                let v = t.lookup(&centre3(3, 2, 5, 3));
                assert!((v - 1.05).abs() < 3e-3, "{v}");
            }
        }
        // Scan order: cell B = (0, 1) is within 35% of all its neighbours' centre values,
        // but its earlier neighbour A = (0, 0) is averaged first (against (1, 0) = 2) and
        // A's mean 2 is more than 35% from B's 1.3, so B is averaged too.
        let g = |_: Dir, o: Dir| {
            let (sx, sy) = crate::bsdf::shirley_chiu::dir_to_square(o);
            let (a, b) = ((sx * 8.0).floor() as i32, (sy * 8.0).floor() as i32);
            let q = 12.0 * (sy * 8.0 - b as f64 - 0.5).powi(2); // 0 at the centre, mean 1
            match (a, b) {
                (0, 0) => 1.0 + q,
                (1, 0) => 2.0,
                _ => 1.3 * (1.0 + 0.1 * q),
            }
        };
        let t = TensorTree::from_fn_sampled(3, c, &opts(true), Sampling::Radiance, g).unwrap();
        let (a, b) = (centre3(3, 1, 0, 0), centre3(3, 1, 0, 1));
        // (means from 4 sub-cell centres per outgoing dimension: 1.94 and 1.42)
        assert!((t.lookup(&a) - 2.0).abs() < 0.08, "A {}", t.lookup(&a));
        assert!((t.lookup(&b) - 1.43).abs() < 0.015, "B {}", t.lookup(&b));
        // goniod's own rule tests against centre values only: B stays at its centre value.
        let own = TensorTree::from_fn_rank3(c, &opts(true), g).unwrap();
        assert!((own.lookup(&b) - 1.3).abs() < 1e-6, "B {}", own.lookup(&b));
    }

    #[test]
    fn bad_options_and_nan_functions_are_errors() {
        let c = Component::new(Side::Front, Hemisphere::Reflection);
        let opts = TreeOptions {
            log2_res: 0,
            ..Default::default()
        };
        assert!(TensorTree::from_fn_rank3(c, &opts, |_, _| 1.0).is_err());
        let opts = TreeOptions {
            log2_res: 3,
            ..Default::default()
        };
        assert!(matches!(
            TensorTree::from_fn_rank3(c, &opts, |_, _| f64::NAN),
            Err(TreeError::NonFinite { .. })
        ));
        let opts = TreeOptions {
            log2_res: 3,
            prune: Prune::Percentile(120.0),
            ..Default::default()
        };
        assert!(TensorTree::from_fn_rank4(c, &opts, |_, _| 1.0).is_err());
    }
}
