//! The builder: options and pruning, the grid split into boxes, each box's values collapsed
//! into leaves where the collapse rule allows.

use super::*;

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
pub(super) struct Stats {
    pub(super) min: f64,
    pub(super) max: f64,
    pub(super) sum: f64,
    pub(super) count: f64,
}

impl Stats {
    pub(super) fn empty() -> Stats {
        Stats {
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            sum: 0.0,
            count: 0.0,
        }
    }
    pub(super) fn add(&mut self, v: f64) {
        self.min = self.min.min(v);
        self.max = self.max.max(v);
        self.sum += v;
        self.count += 1.0;
    }
    pub(super) fn merge(&mut self, o: &Stats) {
        self.min = self.min.min(o.min);
        self.max = self.max.max(o.max);
        self.sum += o.sum;
        self.count += o.count;
    }
    pub(super) fn mean(&self) -> f64 {
        self.sum / self.count
    }
    /// rttree_reduce's variability measure.
    pub(super) fn m(&self) -> f64 {
        ((self.max - self.min) / (self.mean().max(0.0).sqrt() + 0.03)).sqrt()
    }
}

/// The builder's fixed data: grid size, box size, component and the function.
pub(super) struct Grid<'f, F> {
    pub(super) rank: usize,
    pub(super) n: usize,
    /// Side of the dense boxes evaluated at once (a power of two, ≥ 2).
    pub(super) s: usize,
    pub(super) in_sign: f64,
    pub(super) out_sign: f64,
    pub(super) supersample: bool,
    pub(super) sampling: Sampling,
    pub(super) f: &'f F,
    /// [`Sampling::Radiance`]: every incident cell's finished outgoing plane (`n × n`,
    /// row-major), computed once in parallel when they fit in [`CACHE_VALUES`]; otherwise
    /// each box recomputes the planes it needs.
    pub(super) planes: Option<Vec<Vec<f32>>>,
}

/// Upper bound on the values of one dense box (4 MB as f32).
pub(super) const BOX_VALUES: usize = 1 << 20;
/// Up to this many values in total, pass 1 keeps the boxes for pass 2 instead of re-evaluating.
pub(super) const CACHE_VALUES: usize = 1 << 24;

impl<F: Fn(Dir, Dir) -> f64 + Sync> Grid<'_, F> {
    pub(super) fn incident_dir(&self, cell: &[usize]) -> Dir {
        self.incident_at(cell, 0.5, 0.5)
    }

    /// The incident vector at fraction `(u, v)` of incident cell `cell` (`(0.5, 0.5)` is
    /// where the cell's value is taken).
    pub(super) fn incident_at(&self, cell: &[usize], u: f64, v: f64) -> Dir {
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

    pub(super) fn call(&self, i: Dir, o: Dir) -> Result<f64, TreeError> {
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
    pub(super) fn box_values(&self, origin: &[usize; 4]) -> Result<Vec<f32>, TreeError> {
        let (nd, s, n) = (self.rank, self.s, self.n);
        let n_in = nd - 2;
        let mut vals = vec![0f32; s.pow(nd as u32)];
        let out_block = s * s;
        let inc_cells = s.pow(n_in as u32);
        let frame = self.box_frame(origin);
        let mut gauss_points: Vec<Option<Box<super::sampling::GaussPoints>>> = Vec::new();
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
            let block = &mut vals[li * out_block..(li + 1) * out_block];
            if self.sampling == Sampling::Radiance {
                self.radiance_block(&cell, inc, &frame, block)?;
            } else {
                self.centre_block(inc, &frame, &mut gauss_points, block)?;
            }
        }
        Ok(vals)
    }

    /// The outgoing cells of the box starting at `origin`, with a one-cell margin for the
    /// neighbour test.
    fn box_frame(&self, origin: &[usize; 4]) -> BoxFrame {
        let (s, n) = (self.s, self.n);
        let n_in = self.rank - 2;
        let inv = 1.0 / n as f64;
        let (x0, y0) = (origin[n_in], origin[n_in + 1]);
        let ox0 = x0.saturating_sub(1);
        let oy0 = y0.saturating_sub(1);
        let ox1 = (x0 + s + 1).min(n);
        let oy1 = (y0 + s + 1).min(n);
        let (w, h) = (ox1 - ox0, oy1 - oy0);
        // Every incident cell of the box samples the same outgoing directions: made once per
        // box (the centres, and each steep cell's Gauss points when first needed) instead of
        // once per incident cell, with the same arguments, so the same vectors.
        let outs: Vec<Dir> = if self.sampling == Sampling::Radiance {
            Vec::new()
        } else {
            (0..w * h)
                .map(|k| {
                    let (a, b) = (k / h, k % h);
                    square_to_dir_on(
                        ((ox0 + a) as f64 + 0.5) * inv,
                        ((oy0 + b) as f64 + 0.5) * inv,
                        self.out_sign,
                    )
                })
                .collect()
        };
        BoxFrame {
            x0,
            y0,
            ox0,
            oy0,
            w,
            h,
            outs,
        }
    }

    /// [`Sampling::Radiance`]: the box's part of the incident cell's outgoing plane, from
    /// the cached planes or computed up to the box's last row.
    fn radiance_block(
        &self,
        cell: &[usize],
        inc: Dir,
        f: &BoxFrame,
        block: &mut [f32],
    ) -> Result<(), TreeError> {
        let (s, n) = (self.s, self.n);
        let at = if cell.len() == 1 {
            cell[0]
        } else {
            cell[0] * n + cell[1]
        };
        if let Some(p) = self.planes.as_ref().and_then(|p| p.get(at)) {
            for a in 0..s {
                let row = &p[(f.x0 + a) * n + f.y0..(f.x0 + a) * n + f.y0 + s];
                block[a * s..a * s + s].copy_from_slice(row);
            }
        } else {
            let plane = self.radiance_plane(cell, inc, f.x0 + s)?;
            for a in 0..s {
                for b in 0..s {
                    block[a * s + b] = plane[(f.x0 + a) * n + f.y0 + b] as f32;
                }
            }
        }
        Ok(())
    }

    /// [`Sampling::CellCentres`]: each outgoing cell's centre value, or (super-sampling) its
    /// Gauss mean where it differs by more than 35% from a neighbour.
    fn centre_block(
        &self,
        inc: Dir,
        f: &BoxFrame,
        gauss_points: &mut Vec<Option<Box<super::sampling::GaussPoints>>>,
        block: &mut [f32],
    ) -> Result<(), TreeError> {
        let s = self.s;
        let (w, h) = (f.w, f.h);
        let mut centre = vec![0f64; w * h];
        for (c, &o) in centre.iter_mut().zip(&f.outs) {
            *c = self.call(inc, o)?;
        }
        for a in 0..s {
            for b in 0..s {
                let (ga, gb) = (f.x0 + a - f.ox0, f.y0 + b - f.oy0);
                let v = centre[ga * h + gb];
                let mut v_out = v;
                if self.supersample {
                    let differs = |u: f64| {
                        let m = v.abs().max(u.abs());
                        m > 0.0 && (v - u).abs() > 0.35 * m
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
                        if gauss_points.is_empty() {
                            gauss_points.resize_with(s * s, || None);
                        }
                        let pts = gauss_points[a * s + b]
                            .get_or_insert_with(|| Box::new(self.gauss_points(f.x0 + a, f.y0 + b)));
                        v_out = self.gauss_mean_at(inc, pts, v)?;
                    }
                }
                block[a * s + b] = v_out as f32;
            }
        }
        Ok(())
    }
}

/// The outgoing cells a dense box covers, with a one-cell margin: its first cell
/// (`x0`, `y0`), the margin's first cell and size, and (cell centres) the margin's
/// outgoing directions, column-major in `h`.
struct BoxFrame {
    x0: usize,
    y0: usize,
    ox0: usize,
    oy0: usize,
    w: usize,
    h: usize,
    outs: Vec<Dir>,
}

/// Index of a box value at local coordinates `c` (row-major, dimension 0 slowest).
pub(super) fn local_index(c: &[usize; 4], nd: usize, s: usize) -> usize {
    let mut k = 0;
    for &ci in c.iter().take(nd) {
        k = k * s + ci;
    }
    k
}

/// m of every finest (2^rank) block of a box.
pub(super) fn finest_ms(vals: &[f32], nd: usize, s: usize) -> Vec<f32> {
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
pub(super) enum Rule {
    Never,
    Threshold(f64),
    MaxError { rel: f64, abs: f64 },
}

impl Rule {
    pub(super) fn collapse(self, st: &Stats) -> bool {
        match self {
            Rule::Never => false,
            Rule::Threshold(t) => st.max == st.min || st.m() < t,
            Rule::MaxError { rel, abs } => st.max - st.min <= rel * st.mean().abs() + abs,
        }
    }
}

/// Builds the subtree of a box region `[lo, lo + size)` from dense box values.
pub(super) fn build_local(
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
    pub(super) fn build<F>(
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
            grid.cache_planes(cache_limit)?;
        }
        let grid = grid;
        let (rule, mut cache) = grid.prune_rule(opts.prune, cache_limit)?;
        let box_node = |b: usize| -> Result<(Node, Stats), TreeError> {
            let vals = match cache.as_ref().and_then(|c| c[b].as_ref()) {
                Some(m) => std::mem::take(&mut *m.lock().unwrap_or_else(|e| e.into_inner())),
                None => grid.box_values(&grid.box_origin(b))?,
            };
            Ok(build_local(&vals, rank, s, [0; 4], s, rule))
        };
        let boxes = Boxes {
            rank,
            s,
            per_dim: n / s,
            rule,
        };
        let (root, _) = boxes.region([0; 4], n, &box_node)?;
        cache.take();
        Ok(TensorTree { rank, root })
    }
}

/// Values of each dense box kept between the two passes of percentile pruning.
type BoxCache = Vec<Option<std::sync::Mutex<Vec<f32>>>>;

impl<F: Fn(Dir, Dir) -> f64 + Sync> Grid<'_, F> {
    /// [`Sampling::Radiance`]: the scan-order steepness test runs over whole outgoing
    /// planes, so each incident cell's plane is computed once (in parallel) rather than per
    /// box, when all of them fit in `cache_limit` values.
    fn cache_planes(&mut self, cache_limit: usize) -> Result<(), TreeError> {
        let (rank, n) = (self.rank, self.n);
        let n_inc = if rank == 3 { n / 2 } else { n * n };
        if n_inc * n * n > cache_limit {
            return Ok(());
        }
        let planes = (0..n_inc)
            .into_par_iter()
            .map(|k| {
                let cell: Vec<usize> = if rank == 3 {
                    vec![k]
                } else {
                    vec![k / n, k % n]
                };
                let inc = self.incident_dir(&cell);
                let p = self.radiance_plane(&cell, inc, n)?;
                Ok(p.into_iter().map(|v| v as f32).collect())
            })
            .collect::<Result<Vec<Vec<f32>>, TreeError>>()?;
        self.planes = Some(planes);
        Ok(())
    }

    /// The grid origin of dense box `b` (boxes in row-major order).
    fn box_origin(&self, b: usize) -> [usize; 4] {
        let per_dim = self.n / self.s;
        let mut o = [0usize; 4];
        let mut r = b;
        for i in (0..self.rank).rev() {
            o[i] = (r % per_dim) * self.s;
            r /= per_dim;
        }
        o
    }

    /// The collapse rule of `prune`. A percentile needs the threshold over all finest
    /// blocks first: a first pass over the boxes finds it, keeping their values for the
    /// second when the whole grid fits in `cache_limit` values.
    fn prune_rule(
        &self,
        prune: Prune,
        cache_limit: usize,
    ) -> Result<(Rule, Option<BoxCache>), TreeError> {
        let (rank, s) = (self.rank, self.s);
        let nboxes = (self.n / s).pow(rank as u32);
        let total = self.n.pow(rank as u32);
        Ok(match prune {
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
                        let v = self.box_values(&self.box_origin(b))?;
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
                if self.sampling == Sampling::Radiance {
                    // rttree_reduce takes its threshold from a histogram of m in bins of
                    // 1/75: the upper edge of the bin holding the percentile (found with
                    // RADIANCE's own rttree_reduce on Walter trees at -t 50..99).
                    thr = ((thr * 75.0).floor() + 1.0) / 75.0;
                }
                (Rule::Threshold(thr), if keep { Some(cache) } else { None })
            }
        })
    }
}

/// The levels of a tree above its dense boxes.
struct Boxes {
    rank: usize,
    /// Side of a dense box.
    s: usize,
    /// Boxes along each dimension.
    per_dim: usize,
    rule: Rule,
}

impl Boxes {
    /// The node of the region of side `size` at `lo`: a box's own subtree, or the region's
    /// children (in parallel), collapsed when the rule says so.
    fn region<G>(
        &self,
        lo: [usize; 4],
        size: usize,
        box_node: &G,
    ) -> Result<(Node, Stats), TreeError>
    where
        G: Fn(usize) -> Result<(Node, Stats), TreeError> + Sync,
    {
        let (rank, s) = (self.rank, self.s);
        if size == s {
            let mut b = 0;
            for &x in lo.iter().take(rank) {
                b = b * self.per_dim + x / s;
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
                self.region(c, half, box_node)
            })
            .collect::<Result<_, _>>()?;
        let mut st = Stats::empty();
        let mut ch = Vec::with_capacity(children.len());
        for (node, cs) in children {
            st.merge(&cs);
            ch.push(node);
        }
        if self.rule.collapse(&st) {
            return Ok((Node::constant(st.mean() as f32), st));
        }
        Ok((Node::Branch(ch), st))
    }
}
