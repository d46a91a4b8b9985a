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

    // ----- text form -----

    /// Parses the nested `{ ... }` text form (pruned or not). Values may be separated by
    /// spaces, tabs, newlines or commas. Errors name the line, counted from 1 at the start of
    /// `text`; add an offset with [`TensorTree::parse_at`].
    pub fn parse(text: &str, rank: usize) -> Result<TensorTree, TreeError> {
        Self::parse_at(text, rank, 1)
    }

    /// As [`TensorTree::parse`], with `first_line` the line number of the text's first line.
    pub fn parse_at(text: &str, rank: usize, first_line: usize) -> Result<TensorTree, TreeError> {
        if rank != 3 && rank != 4 {
            return Err(TreeError::Rank(rank));
        }
        let mut t = Tokens {
            s: text.as_bytes(),
            i: 0,
            line: first_line,
        };
        let root = match t.next()? {
            Some(Tok::Open) => parse_node(&mut t, rank, 0)?,
            Some(Tok::Close) => return Err(t.err("'}' without a matching '{'")),
            Some(Tok::Num(_)) => return Err(t.err("a value outside any '{ }'")),
            None => return Err(t.err("empty tensor tree")),
        };
        if let Some(tok) = t.next()? {
            let what = match tok {
                Tok::Open => "another '{'",
                Tok::Close => "an unbalanced '}'",
                Tok::Num(_) => "a value",
            };
            return Err(t.err(&format!("{what} after the end of the tree")));
        }
        Ok(TensorTree { rank, root })
    }

    /// Writes the text form. Values use the shortest representation that reads back to the
    /// same `f32`, so a write/read round trip is exact.
    pub fn write_text(&self, out: &mut String) {
        fn num(out: &mut String, v: f32) {
            write_f32(out, v);
        }
        fn walk(n: &Node, out: &mut String) {
            match n {
                Node::Leaf { values, .. } => {
                    out.push_str("{ ");
                    for &v in values {
                        num(out, v);
                        out.push(' ');
                    }
                    out.push_str("}\n");
                }
                Node::Branch(ch) => {
                    out.push_str("{\n");
                    for c in ch {
                        walk(c, out);
                    }
                    out.push_str("}\n");
                }
            }
        }
        walk(&self.root, out);
    }

    /// The text form as a new string.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        self.write_text(&mut s);
        s
    }
}

/// Writes the shortest text that reads back to the same `f32`: plain or exponent notation,
/// whichever is shorter (`0.17` rather than `1.7e-1`, `1e-5` rather than `0.00001`).
pub fn write_f32(out: &mut String, v: f32) {
    if v == 0.0 {
        out.push('0');
        return;
    }
    let plain = format!("{v}");
    let exp = format!("{v:e}");
    out.push_str(if exp.len() < plain.len() {
        &exp
    } else {
        &plain
    });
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

// ----- tokenizer and parser -----

enum Tok {
    Open,
    Close,
    Num(f64),
}

struct Tokens<'a> {
    s: &'a [u8],
    i: usize,
    line: usize,
}

impl Tokens<'_> {
    fn err(&self, msg: &str) -> TreeError {
        TreeError::Syntax {
            line: self.line,
            msg: msg.to_string(),
        }
    }

    fn next(&mut self) -> Result<Option<Tok>, TreeError> {
        while self.i < self.s.len() {
            let c = self.s[self.i];
            match c {
                b'\n' => {
                    self.line += 1;
                    self.i += 1;
                }
                b' ' | b'\t' | b'\r' | b',' => self.i += 1,
                b'{' => {
                    self.i += 1;
                    return Ok(Some(Tok::Open));
                }
                b'}' => {
                    self.i += 1;
                    return Ok(Some(Tok::Close));
                }
                _ => {
                    let start = self.i;
                    while self.i < self.s.len()
                        && !matches!(
                            self.s[self.i],
                            b' ' | b'\t' | b'\r' | b'\n' | b',' | b'{' | b'}'
                        )
                    {
                        self.i += 1;
                    }
                    let word = String::from_utf8_lossy(&self.s[start..self.i]);
                    let v: f64 = word
                        .parse()
                        .map_err(|_| self.err(&format!("'{word}' is not a number")))?;
                    if !v.is_finite() || !(v as f32).is_finite() {
                        return Err(self.err(&format!("value '{word}' is not a finite number")));
                    }
                    if v < 0.0 {
                        return Err(self.err(&format!("negative BSDF value {word}")));
                    }
                    return Ok(Some(Tok::Num(v)));
                }
            }
        }
        Ok(None)
    }
}

/// Parses one node after its opening `{`.
fn parse_node(t: &mut Tokens, rank: usize, depth: usize) -> Result<Node, TreeError> {
    if depth >= MAX_DEPTH {
        return Err(t.err("tree nested too deeply"));
    }
    let open_line = t.line;
    match t.next()? {
        None => Err(t.err(&format!(
            "tree ends inside the '{{' opened on line {open_line}"
        ))),
        Some(Tok::Close) => Err(t.err("empty '{ }'")),
        Some(Tok::Open) => {
            let nch = 1usize << rank;
            let mut ch = Vec::with_capacity(nch);
            ch.push(parse_node(t, rank, depth + 1)?);
            while ch.len() < nch {
                match t.next()? {
                    Some(Tok::Open) => ch.push(parse_node(t, rank, depth + 1)?),
                    Some(Tok::Close) => {
                        return Err(t.err(&format!(
                            "branch opened on line {open_line} has {} children, not {nch}",
                            ch.len()
                        )))
                    }
                    Some(Tok::Num(_)) => return Err(t.err("a value among a branch's children")),
                    None => {
                        return Err(t.err(&format!(
                            "tree ends inside the branch opened on line {open_line}"
                        )))
                    }
                }
            }
            match t.next()? {
                Some(Tok::Close) => Ok(Node::Branch(ch)),
                Some(_) => Err(t.err(&format!(
                    "branch opened on line {open_line} has more than {nch} children"
                ))),
                None => Err(t.err(&format!(
                    "tree ends inside the branch opened on line {open_line}"
                ))),
            }
        }
        Some(Tok::Num(v)) => {
            let mut values = vec![v as f32];
            loop {
                match t.next()? {
                    Some(Tok::Num(v)) => values.push(v as f32),
                    Some(Tok::Close) => break,
                    Some(Tok::Open) => return Err(t.err("'{' inside a leaf's values")),
                    None => {
                        return Err(t.err(&format!(
                            "tree ends inside the leaf opened on line {open_line}"
                        )))
                    }
                }
                if values.len() > 1 << MAX_LEAF_LOG2_TOTAL {
                    return Err(t.err("leaf too large"));
                }
            }
            let n = values.len();
            let log2 = (0..=MAX_LEAF_LOG2_TOTAL / rank as u32)
                .find(|&k| 1usize << (k * rank as u32) == n)
                .ok_or_else(|| {
                    t.err(&format!(
                        "leaf opened on line {open_line} holds {n} values; a rank-{rank} leaf holds 2^(k*{rank})"
                    ))
                })?;
            Ok(Node::Leaf {
                log2: log2 as u8,
                values,
            })
        }
    }
}

// ----- builder -----

/// How a built tree is pruned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Prune {
    /// Keep every finest cell.
    None,
    /// `rttree_reduce`'s rule: per node m = sqrt((max − min)/(sqrt(mean) + 0.03)); the
    /// threshold is this percentile (RADIANCE's default 90) of m over the finest 2^rank blocks;
    /// a node with m below it (or constant) becomes its mean.
    Percentile(f64),
    /// Error-bounded: a node becomes its mean when max − min ≤ rel · mean + abs, so no value
    /// moves by more than that.
    MaxError { rel: f64, abs: f64 },
}

/// Options for [`TensorTree::from_fn_rank3`] and [`TensorTree::from_fn_rank4`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TreeOptions {
    /// 2^log2_res cells per dimension (`bsdf2ttree -g`), 1..=10.
    pub log2_res: u32,
    /// Super-sample outgoing cells that differ from a neighbour by more than 35% (an average
    /// over the cell instead of its centre value), as `bsdf2ttree` does; [`Sampling`] says
    /// exactly how.
    pub supersample: bool,
    pub prune: Prune,
}

/// Where the builder evaluates the function inside a cell.
///
/// Both modes give each cell the function's value at one position unless the cell is
/// "steep" (its outgoing centre value differs from a neighbour's), and then an average over
/// the cell. They differ in the positions, the steepness test and what is averaged:
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Sampling {
    /// goniod's own sampling (the Ward route's trees): rank-3 incident vectors exactly in
    /// the plane phi = 180 degrees; a cell is steep when it differs from a neighbour by more
    /// than 35% of the larger value; a steep cell is the mean over its outgoing extent at the
    /// incident centre, by an adaptive 2 × 2 Gauss-Legendre rule (4 or 16 calls).
    #[default]
    CellCentres,
    /// What `bsdf2ttree -t3`/`-t4 -f FILE.cal FUNC` computes from the same function, found by
    /// probing RADIANCE 5 (pyradiance 1.3.1) with .cal functions that return their arguments
    /// (`tests/interop_ttree_sampling.rs` checks every point below against it):
    /// * rank 3: incident cell `k` of `n` is the vector `x = 2(k + ½)/n − 1`,
    ///   `y = ∓½/n` (minus for even `k`, plus for odd: RADIANCE zig-zags off the plane),
    ///   `z = ±sqrt(1 − x² − y²)`; rank 4: the reversed centre of the incident square cell;
    /// * outgoing: the centre of the square cell on the component's side;
    /// * a cell is steep when its outgoing centre value `a` and the value `b` of one of its
    ///   four outgoing neighbours (same incident cell, no wrap) differ by more than 35% of
    ///   their mean: `|a − b| > 0.35 (a + b)/2` (the threshold lies between ratios 1.4235 and
    ///   1.4250, and 1.175/0.825 = 1.4242). Cells are tested in row-major order (outgoing
    ///   square x slowest) and a steep cell's mean replaces its value at once, so `b` is the
    ///   final value for the two earlier neighbours and the centre value for the later two;
    /// * a steep cell is the mean over the whole cell *including its incident extent*
    ///   (rank 3: `x` across the incident cell and `y` over `[0, 1/n)` on the row's side;
    ///   rank 4: the incident square cell). RADIANCE estimates that mean from 64 random
    ///   samples, stratified only into the 16 half-cell orthants of the 4-D cell; goniod
    ///   computes it from 4 × 4 incident × 4 × 4 outgoing sub-cell centres. The two agree in
    ///   expectation; cell by cell they differ by RADIANCE's sampling noise, which cannot be
    ///   reproduced (its random sequence is not drand48's nor glibc random()'s in any order
    ///   we tried).
    Radiance,
}

impl Default for TreeOptions {
    fn default() -> Self {
        TreeOptions {
            log2_res: 6,
            supersample: true,
            prune: Prune::Percentile(90.0),
        }
    }
}

/// Summary statistics of a block of values.
#[derive(Clone, Copy, Debug)]
struct Stats {
    min: f64,
    max: f64,
    sum: f64,
    count: f64,
}

impl Stats {
    fn empty() -> Stats {
        Stats {
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            sum: 0.0,
            count: 0.0,
        }
    }
    fn add(&mut self, v: f64) {
        self.min = self.min.min(v);
        self.max = self.max.max(v);
        self.sum += v;
        self.count += 1.0;
    }
    fn merge(&mut self, o: &Stats) {
        self.min = self.min.min(o.min);
        self.max = self.max.max(o.max);
        self.sum += o.sum;
        self.count += o.count;
    }
    fn mean(&self) -> f64 {
        self.sum / self.count
    }
    /// rttree_reduce's variability measure.
    fn m(&self) -> f64 {
        ((self.max - self.min) / (self.mean().max(0.0).sqrt() + 0.03)).sqrt()
    }
}

/// The builder's fixed data: grid size, box size, component and the function.
struct Grid<'f, F> {
    rank: usize,
    n: usize,
    /// Side of the dense boxes evaluated at once (a power of two, ≥ 2).
    s: usize,
    in_sign: f64,
    out_sign: f64,
    supersample: bool,
    sampling: Sampling,
    f: &'f F,
    /// [`Sampling::Radiance`]: every incident cell's finished outgoing plane (`n × n`,
    /// row-major), computed once in parallel when they fit in [`CACHE_VALUES`]; otherwise
    /// each box recomputes the planes it needs.
    planes: Option<Vec<Vec<f32>>>,
}

/// Upper bound on the values of one dense box (4 MB as f32).
const BOX_VALUES: usize = 1 << 20;
/// Up to this many values in total, pass 1 keeps the boxes for pass 2 instead of re-evaluating.
const CACHE_VALUES: usize = 1 << 24;

impl<F: Fn(Dir, Dir) -> f64 + Sync> Grid<'_, F> {
    fn incident_dir(&self, cell: &[usize]) -> Dir {
        self.incident_at(cell, 0.5, 0.5)
    }

    /// The incident vector at fraction `(u, v)` of incident cell `cell` (`(0.5, 0.5)` is
    /// where the cell's value is taken).
    fn incident_at(&self, cell: &[usize], u: f64, v: f64) -> Dir {
        let inv = 1.0 / self.n as f64;
        if self.rank == 3 && self.sampling == Sampling::Radiance {
            let x = 2.0 * (cell[0] as f64 + u) * inv - 1.0;
            let side = if cell[0].is_multiple_of(2) { -1.0 } else { 1.0 };
            let y = side * v * inv;
            let z = (1.0 - x * x - y * y).max(0.0).sqrt();
            Dir::from_xyz(x, y, self.in_sign * z).unwrap_or(Dir::FRONT_NORMAL)
        } else if self.rank == 3 {
            let p0 = (cell[0] as f64 + 0.5) * inv;
            let st = (1.0 - 2.0 * p0).clamp(0.0, 1.0);
            let ct = (1.0 - st * st).max(0.0).sqrt();
            Dir::from_unit(glam::DVec3::new(-st, 0.0, self.in_sign * ct))
        } else {
            let (dx, dy) = square_to_disk((cell[0] as f64 + u) * inv, (cell[1] as f64 + v) * inv);
            let z = (1.0 - dx * dx - dy * dy).max(0.0).sqrt();
            Dir::from_xyz(-dx, -dy, self.in_sign * z).unwrap_or(Dir::FRONT_NORMAL)
        }
    }

    fn call(&self, i: Dir, o: Dir) -> Result<f64, TreeError> {
        let v = (self.f)(i, o);
        if !v.is_finite() {
            return Err(TreeError::NonFinite {
                value: v,
                incident: i,
                outgoing: o,
            });
        }
        // A BSDF cannot be negative; measurement noise below zero is clamped.
        Ok(v.max(0.0))
    }

    /// Dense values of the box whose cells start at `origin` (side `s`), row-major with
    /// dimension 0 slowest.
    fn box_values(&self, origin: &[usize; 4]) -> Result<Vec<f32>, TreeError> {
        let (nd, s, n) = (self.rank, self.s, self.n);
        let n_in = nd - 2;
        let mut vals = vec![0f32; s.pow(nd as u32)];
        let out_block = s * s;
        let inc_cells = s.pow(n_in as u32);
        let inv = 1.0 / n as f64;
        let (x0, y0) = (origin[n_in], origin[n_in + 1]);
        for li in 0..inc_cells {
            let cell: Vec<usize> = if n_in == 1 {
                vec![origin[0] + li]
            } else {
                vec![origin[0] + li / s, origin[1] + li % s]
            };
            if nd == 3 && cell[0] >= n / 2 {
                continue; // the unused upper half of dimension 0 stays zero
            }
            let inc = self.incident_dir(&cell);
            if self.sampling == Sampling::Radiance {
                let base = li * out_block;
                let at = if n_in == 1 {
                    cell[0]
                } else {
                    cell[0] * n + cell[1]
                };
                if let Some(p) = self.planes.as_ref().and_then(|p| p.get(at)) {
                    for a in 0..s {
                        let row = &p[(x0 + a) * n + y0..(x0 + a) * n + y0 + s];
                        vals[base + a * s..base + a * s + s].copy_from_slice(row);
                    }
                } else {
                    let plane = self.radiance_plane(&cell, inc, x0 + s)?;
                    for a in 0..s {
                        for b in 0..s {
                            vals[base + a * s + b] = plane[(x0 + a) * n + y0 + b] as f32;
                        }
                    }
                }
                continue;
            }
            // Centres with a one-cell margin, for the neighbour test.
            let ox0 = x0.saturating_sub(1);
            let oy0 = y0.saturating_sub(1);
            let ox1 = (x0 + s + 1).min(n);
            let oy1 = (y0 + s + 1).min(n);
            let (w, h) = (ox1 - ox0, oy1 - oy0);
            let mut centre = vec![0f64; w * h];
            for a in 0..w {
                for b in 0..h {
                    let o = square_to_dir_on(
                        ((ox0 + a) as f64 + 0.5) * inv,
                        ((oy0 + b) as f64 + 0.5) * inv,
                        self.out_sign,
                    );
                    centre[a * h + b] = self.call(inc, o)?;
                }
            }
            let base = li * out_block;
            for a in 0..s {
                for b in 0..s {
                    let (ga, gb) = (x0 + a - ox0, y0 + b - oy0);
                    let v = centre[ga * h + gb];
                    let mut v_out = v;
                    if self.supersample {
                        let radiance = self.sampling == Sampling::Radiance;
                        let differs = |u: f64| {
                            if radiance {
                                (v - u).abs() > 0.35 * 0.5 * (v + u)
                            } else {
                                let m = v.abs().max(u.abs());
                                m > 0.0 && (v - u).abs() > 0.35 * m
                            }
                        };
                        let mut flag = false;
                        if ga > 0 {
                            flag |= differs(centre[(ga - 1) * h + gb]);
                        }
                        if ga + 1 < w {
                            flag |= differs(centre[(ga + 1) * h + gb]);
                        }
                        if gb > 0 {
                            flag |= differs(centre[ga * h + gb - 1]);
                        }
                        if gb + 1 < h {
                            flag |= differs(centre[ga * h + gb + 1]);
                        }
                        if flag {
                            v_out = if radiance {
                                self.cell_mean(&cell, inc, x0 + a, y0 + b)?
                            } else {
                                self.gauss_mean(inc, x0 + a, y0 + b, v)?
                            };
                        }
                    }
                    vals[base + a * s + b] = v_out as f32;
                }
            }
        }
        Ok(vals)
    }
}

impl<F: Fn(Dir, Dir) -> f64 + Sync> Grid<'_, F> {
    /// The outgoing plane of incident cell `cell` as [`Sampling::Radiance`] fills it, for
    /// outgoing rows `0..rows` (the rest holds centre values): centre values first, then one
    /// pass in row-major order (outgoing x slowest) that replaces a steep cell by its mean at
    /// once, so a cell's later neighbours are tested against that mean, not its centre value
    /// (RADIANCE flags cells whose pairs with their centre-valued neighbours are all below the
    /// threshold, next to a replaced one).
    fn radiance_plane(&self, cell: &[usize], inc: Dir, rows: usize) -> Result<Vec<f64>, TreeError> {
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

    /// [`Sampling::CellCentres`]' mean of steep outgoing cell `(oa, ob)` with the incident
    /// direction `inc` held, given its centre value: the 2 × 2 Gauss-Legendre rule (exact
    /// for cubics in each coordinate; on a Gaussian lobe whose sigma is 0.8 cell widths it is
    /// within 0.3% where 4 × 4 midpoints were 0.7% off), and where that differs from the
    /// centre value by more than [`GAUSS_REFINE`] (the lobe is narrower than the cell), the
    /// same rule on each quarter of the cell (16 calls; within 0.2% down to sigma 0.3
    /// cells). Steep cells are nearly half of a frosted-glass transmission tree at `-g 6`,
    /// and 4 calls instead of 16 for most of them cut its build time by about half.
    fn gauss_mean(&self, inc: Dir, oa: usize, ob: usize, centre: f64) -> Result<f64, TreeError> {
        let inv = 1.0 / self.n as f64;
        let h = 0.5 / 3f64.sqrt();
        let mean_over = |parts: usize| -> Result<f64, TreeError> {
            let mut sum = 0.0;
            let step = 1.0 / parts as f64;
            for pu in 0..parts {
                for pt in 0..parts {
                    for du in [0.5 - h, 0.5 + h] {
                        for dt in [0.5 - h, 0.5 + h] {
                            let o = square_to_dir_on(
                                (oa as f64 + (pu as f64 + du) * step) * inv,
                                (ob as f64 + (pt as f64 + dt) * step) * inv,
                                self.out_sign,
                            );
                            sum += self.call(inc, o)?;
                        }
                    }
                }
            }
            Ok(sum / (4 * parts * parts) as f64)
        };
        let g = mean_over(1)?;
        let m = g.abs().max(centre.abs());
        if m > 0.0 && (g - centre).abs() > GAUSS_REFINE * m {
            mean_over(2)
        } else {
            Ok(g)
        }
    }

    /// The mean of a steep cell under [`Sampling::Radiance`]: 4 × 4 outgoing and 4 × 4
    /// incident sub-cell centres of incident cell `cell` (for [`Sampling::CellCentres`],
    /// 4 × 4 outgoing sub-cell centres at `inc`; the builder itself uses
    /// [`Grid::gauss_mean`] there).
    fn cell_mean(&self, cell: &[usize], inc: Dir, oa: usize, ob: usize) -> Result<f64, TreeError> {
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
/// which the rule loses its order: at 15% a cell near the normal was 1% off where 4 × 4
/// midpoints were 0.6% off, at 8% a 2-cell lobe 0.56% against 0.27%. At 5% it is no worse
/// than the midpoints on lobes 0.3-2 cells wide (the unit test), at ~0.38 M calls instead of
/// 1.07 M on the frosted-glass tree.
const GAUSS_REFINE: f64 = 0.05;

/// Sub-cell centres per dimension of a steep cell's mean under [`Sampling::Radiance`]:
/// incident (x and y) and outgoing (square x and y). RADIANCE's 64 random samples are an
/// unbiased estimate of the 4-D cell mean; goniod's midpoint rule falls slightly below it on
/// Walter lobes (mean difference in units of RADIANCE's sampling sigma, over the super-sampled
/// cells of `tests/interop_ttree_sampling.rs`): 2 × 2 incident × 8 × 8 outgoing −0.2 to −0.5;
/// 4 × 4 × 4 × 4 (256 calls, chosen) −0.13 to −0.17; 4 × 4 × 8 × 8 (1024 calls, 4× the
/// cost) −0.05 to −0.1. Incident resolution matters more than outgoing.
const SUB_IN_X: usize = 4;
const SUB_IN_Y: usize = 4;
const SUB_OUT: usize = 4;

/// Index of a box value at local coordinates `c` (row-major, dimension 0 slowest).
fn local_index(c: &[usize; 4], nd: usize, s: usize) -> usize {
    let mut k = 0;
    for &ci in c.iter().take(nd) {
        k = k * s + ci;
    }
    k
}

/// m of every finest (2^rank) block of a box.
fn finest_ms(vals: &[f32], nd: usize, s: usize) -> Vec<f32> {
    let half = s / 2;
    let nblocks = half.pow(nd as u32);
    let mut out = Vec::with_capacity(nblocks);
    for b in 0..nblocks {
        let mut c = [0usize; 4];
        let mut r = b;
        for i in (0..nd).rev() {
            c[i] = (r % half) * 2;
            r /= half;
        }
        let mut st = Stats::empty();
        for corner in 0..(1usize << nd) {
            let mut cc = c;
            for (i, x) in cc.iter_mut().enumerate().take(nd) {
                *x += (corner >> i) & 1;
            }
            st.add(vals[local_index(&cc, nd, s)] as f64);
        }
        out.push(st.m() as f32);
    }
    out
}

/// The collapse rule, fixed once the threshold is known.
#[derive(Clone, Copy)]
enum Rule {
    Never,
    Threshold(f64),
    MaxError { rel: f64, abs: f64 },
}

impl Rule {
    fn collapse(self, st: &Stats) -> bool {
        match self {
            Rule::Never => false,
            Rule::Threshold(t) => st.max == st.min || st.m() < t,
            Rule::MaxError { rel, abs } => st.max - st.min <= rel * st.mean().abs() + abs,
        }
    }
}

/// Builds the subtree of a box region `[lo, lo + size)` from dense box values.
fn build_local(
    vals: &[f32],
    nd: usize,
    s: usize,
    lo: [usize; 4],
    size: usize,
    rule: Rule,
) -> (Node, Stats) {
    if size == 2 {
        let mut values = Vec::with_capacity(1 << nd);
        let mut st = Stats::empty();
        // Leaf grid: row-major, dimension 0 slowest.
        for k in 0..(1usize << nd) {
            let mut c = lo;
            for (i, x) in c.iter_mut().enumerate().take(nd) {
                *x += (k >> (nd - 1 - i)) & 1;
            }
            let v = vals[local_index(&c, nd, s)];
            st.add(v as f64);
            values.push(v);
        }
        if rule.collapse(&st) {
            return (Node::constant(st.mean() as f32), st);
        }
        return (Node::Leaf { log2: 1, values }, st);
    }
    let half = size / 2;
    let mut ch = Vec::with_capacity(1 << nd);
    let mut st = Stats::empty();
    // Children: bit i of n set = upper half of dimension i.
    for n in 0..(1usize << nd) {
        let mut c = lo;
        for (i, x) in c.iter_mut().enumerate().take(nd) {
            *x += ((n >> i) & 1) * half;
        }
        let (node, cs) = build_local(vals, nd, s, c, half, rule);
        st.merge(&cs);
        ch.push(node);
    }
    if rule.collapse(&st) {
        return (Node::constant(st.mean() as f32), st);
    }
    (Node::Branch(ch), st)
}

impl TensorTree {
    /// Builds a rank-3 (isotropic) tree for `component` from `f(incident, outgoing)`,
    /// with goniod's own [`Sampling::CellCentres`], close to `bsdf2ttree -t3 -g log2_res`
    /// ([`TensorTree::from_fn_sampled`] with [`Sampling::Radiance`] is the exact match): each
    /// cell's value is `f` at the centre of its incident cell (dimension 0) and of its
    /// outgoing cell, with outgoing cells that differ by more than 35% from a neighbour
    /// averaged over the cell (adaptive 2 × 2 Gauss-Legendre). `f` is only called with incident vectors in the
    /// plane phi = 180 degrees (the tree's frame).
    ///
    /// Memory stays bounded: the grid is evaluated in dense boxes of at most 2^20 values, in
    /// parallel, and each box is pruned into its subtree at once. Percentile pruning needs the
    /// threshold over all finest blocks first: up to 2^24 values the boxes are kept between
    /// the two passes, above that they are evaluated twice.
    pub fn from_fn_rank3<F>(
        component: Component,
        opts: &TreeOptions,
        f: F,
    ) -> Result<TensorTree, TreeError>
    where
        F: Fn(Dir, Dir) -> f64 + Sync,
    {
        Self::build(
            3,
            component,
            opts,
            Sampling::CellCentres,
            &f,
            BOX_VALUES,
            CACHE_VALUES,
        )
    }

    /// Builds a rank-4 (anisotropic) tree; see [`TensorTree::from_fn_rank3`]. Incident cells
    /// are centred on the incident square (of the reversed vector).
    pub fn from_fn_rank4<F>(
        component: Component,
        opts: &TreeOptions,
        f: F,
    ) -> Result<TensorTree, TreeError>
    where
        F: Fn(Dir, Dir) -> f64 + Sync,
    {
        Self::build(
            4,
            component,
            opts,
            Sampling::CellCentres,
            &f,
            BOX_VALUES,
            CACHE_VALUES,
        )
    }

    /// Builds a rank-3 or rank-4 tree with the chosen [`Sampling`]: `from_fn_rank3` and
    /// `from_fn_rank4` are this with [`Sampling::CellCentres`]; [`Sampling::Radiance`]
    /// gives the tree `bsdf2ttree -t3`/`-t4` builds from the same function (up to its
    /// random super-sampling noise).
    pub fn from_fn_sampled<F>(
        rank: usize,
        component: Component,
        opts: &TreeOptions,
        sampling: Sampling,
        f: F,
    ) -> Result<TensorTree, TreeError>
    where
        F: Fn(Dir, Dir) -> f64 + Sync,
    {
        if rank != 3 && rank != 4 {
            return Err(TreeError::Rank(rank));
        }
        Self::build(
            rank,
            component,
            opts,
            sampling,
            &f,
            BOX_VALUES,
            CACHE_VALUES,
        )
    }

    #[allow(clippy::too_many_arguments)]
    fn build<F>(
        rank: usize,
        component: Component,
        opts: &TreeOptions,
        sampling: Sampling,
        f: &F,
        box_limit: usize,
        cache_limit: usize,
    ) -> Result<TensorTree, TreeError>
    where
        F: Fn(Dir, Dir) -> f64 + Sync,
    {
        if !(1..=10).contains(&opts.log2_res) || (rank == 4 && opts.log2_res > 8) {
            return Err(TreeError::Resolution(opts.log2_res));
        }
        let n = 1usize << opts.log2_res;
        let mut s = n;
        while s > 2 && s.pow(rank as u32) > box_limit {
            s /= 2;
        }
        let mut grid = Grid {
            rank,
            n,
            s,
            in_sign: component.source.sign(),
            out_sign: component.detector().sign(),
            supersample: opts.supersample,
            sampling,
            f,
            planes: None,
        };
        if sampling == Sampling::Radiance {
            // The scan-order steepness test runs over whole outgoing planes: compute each
            // incident cell's plane once (in parallel) rather than per box.
            let n_inc = if rank == 3 { n / 2 } else { n * n };
            if n_inc * n * n <= cache_limit {
                let planes = (0..n_inc)
                    .into_par_iter()
                    .map(|k| {
                        let cell: Vec<usize> = if rank == 3 {
                            vec![k]
                        } else {
                            vec![k / n, k % n]
                        };
                        let inc = grid.incident_dir(&cell);
                        let p = grid.radiance_plane(&cell, inc, n)?;
                        Ok(p.into_iter().map(|v| v as f32).collect())
                    })
                    .collect::<Result<Vec<Vec<f32>>, TreeError>>()?;
                grid.planes = Some(planes);
            }
        }
        let grid = grid;
        let per_dim = n / s;
        let nboxes = per_dim.pow(rank as u32);
        let origin_of = |b: usize| {
            let mut o = [0usize; 4];
            let mut r = b;
            for i in (0..rank).rev() {
                o[i] = (r % per_dim) * s;
                r /= per_dim;
            }
            o
        };
        let total = n.pow(rank as u32);
        let (rule, mut cache) = match opts.prune {
            Prune::None => (Rule::Never, None),
            Prune::MaxError { rel, abs } => {
                if !(rel >= 0.0 && abs >= 0.0) {
                    return Err(TreeError::Prune(format!("rel {rel}, abs {abs}")));
                }
                (Rule::MaxError { rel, abs }, None)
            }
            Prune::Percentile(p) => {
                if !(0.0..=100.0).contains(&p) {
                    return Err(TreeError::Prune(format!("percentile {p}")));
                }
                let keep = total <= cache_limit;
                let pass1: Vec<(Option<Vec<f32>>, Vec<f32>)> = (0..nboxes)
                    .into_par_iter()
                    .map(|b| {
                        let v = grid.box_values(&origin_of(b))?;
                        let ms = finest_ms(&v, rank, s);
                        Ok((keep.then_some(v), ms))
                    })
                    .collect::<Result<_, TreeError>>()?;
                let mut ms: Vec<f32> = Vec::with_capacity(total >> rank);
                let mut cache = Vec::with_capacity(nboxes);
                for (v, m) in pass1 {
                    ms.extend(m);
                    cache.push(v.map(std::sync::Mutex::new));
                }
                let k = ((p / 100.0) * (ms.len() - 1) as f64).round() as usize;
                let (_, thr, _) = ms.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
                let mut thr = *thr as f64;
                if sampling == Sampling::Radiance {
                    // rttree_reduce takes its threshold from a histogram of m in bins of
                    // 1/75: the upper edge of the bin holding the percentile (found with
                    // RADIANCE's own rttree_reduce on Walter trees at -t 50..99).
                    thr = ((thr * 75.0).floor() + 1.0) / 75.0;
                }
                (Rule::Threshold(thr), if keep { Some(cache) } else { None })
            }
        };
        let box_node = |b: usize| -> Result<(Node, Stats), TreeError> {
            let vals = match cache.as_ref().and_then(|c| c[b].as_ref()) {
                Some(m) => std::mem::take(&mut *m.lock().unwrap_or_else(|e| e.into_inner())),
                None => grid.box_values(&origin_of(b))?,
            };
            Ok(build_local(&vals, rank, s, [0; 4], s, rule))
        };
        // Assemble the levels above the boxes; box index of a region origin is row-major.
        fn region<G>(
            lo: [usize; 4],
            size: usize,
            rank: usize,
            s: usize,
            per_dim: usize,
            rule: Rule,
            box_node: &G,
        ) -> Result<(Node, Stats), TreeError>
        where
            G: Fn(usize) -> Result<(Node, Stats), TreeError> + Sync,
        {
            if size == s {
                let mut b = 0;
                for &x in lo.iter().take(rank) {
                    b = b * per_dim + x / s;
                }
                return box_node(b);
            }
            let half = size / 2;
            let children: Vec<(Node, Stats)> = (0..(1usize << rank))
                .into_par_iter()
                .map(|n| {
                    let mut c = lo;
                    for (i, x) in c.iter_mut().enumerate().take(rank) {
                        *x += ((n >> i) & 1) * half;
                    }
                    region(c, half, rank, s, per_dim, rule, box_node)
                })
                .collect::<Result<_, _>>()?;
            let mut st = Stats::empty();
            let mut ch = Vec::with_capacity(children.len());
            for (node, cs) in children {
                st.merge(&cs);
                ch.push(node);
            }
            if rule.collapse(&st) {
                return Ok((Node::constant(st.mean() as f32), st));
            }
            Ok((Node::Branch(ch), st))
        }
        let (root, _) = region([0; 4], n, rank, s, per_dim, rule, &box_node)?;
        cache.take();
        Ok(TensorTree { rank, root })
    }
}

#[cfg(test)]
mod tests {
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
