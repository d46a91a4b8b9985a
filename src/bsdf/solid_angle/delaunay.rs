//! A planar Delaunay triangulation of points inside a convex ring of "ghost" vertices, built
//! for one thing: the Voronoi cells of a pgII scan after the equal-area projection.
//!
//! The general-purpose library this replaces keeps a doubly-connected edge list with handles
//! and checks; here the ring of ghosts is triangulated first (as a fan: its vertices are
//! cocircular, so any triangulation of them is Delaunay) and every real point lies strictly
//! inside it, so an insertion never extends the hull and needs no boundary cases. Triangles are
//! three vertex indices and three neighbour indices in flat arrays; a point is located by a
//! walk that starts from the triangle last made in its cell of a coarse grid (about two points
//! per cell; the last triangle made before the cell has one), and inserted by Lawson flips.
//! The start changes only the walk's length (8.0 -> 5.6 steps per point on pgII rings), never
//! the triangle it finds. Both predicates
//! (orientation and in-circle) are exact (`robust`, Shewchuk's adaptive arithmetic), so the
//! triangulation is a true Delaunay triangulation whatever the rounding: on pgII rings and
//! regular patches nearly every quadruple of neighbours is close to cocircular. Where four
//! points are exactly cocircular the edge between them is kept (no flip), which also bounds
//! the flips.

use robust::{incircle, orient2d, Coord};

/// No neighbour (an edge of the ghost ring).
pub(super) const NONE: u32 = u32::MAX;

/// Why a point could not be inserted (not expected for deduplicated points inside the ring).
#[derive(Debug, Clone, PartialEq)]
pub(super) enum InsertError {
    /// The point coincides with vertex `vertex` (the input was not deduplicated).
    Duplicate { point: u32, vertex: u32 },
    /// The point lies outside the ghost ring.
    Outside { point: u32 },
}

/// One triangle: counter-clockwise vertices `v`, and `n[i]` the neighbour across the edge
/// opposite `v[i]` (from `v[i + 1]` to `v[i + 2]`, indices mod 3). Vertices and neighbours
/// side by side: a step of the walk or a flip reads one cache line per triangle.
#[derive(Clone, Copy, Debug)]
pub(super) struct Tri {
    pub v: [u32; 3],
    pub n: [u32; 3],
}

/// The triangulation: vertex `k` is `pts[k]`.
pub(super) struct Delaunay<'a> {
    pub pts: &'a [[f64; 2]],
    pub tri: Vec<Tri>,
    /// Triangle the next walk starts from.
    last: u32,
    /// Triangles whose edge opposite vertex 0 (the new point) may need a flip.
    stack: Vec<u32>,
    /// State of the walk's choice of first edge (deterministic).
    walk_rng: u64,
    /// Walk steps and flips so far (for the throughput check).
    pub steps: u64,
    pub flips: u64,
    /// A coarse grid over the real points' box: per cell, a triangle made by the last
    /// insertion there (`NONE` before any), where the next walk into that cell starts.
    grid: Vec<u32>,
    grid_n: usize,
    grid_lo: f64,
    grid_scale: f64,
}

#[inline]
fn c(p: [f64; 2]) -> Coord<f64> {
    Coord { x: p[0], y: p[1] }
}

#[inline]
fn next(i: usize) -> usize {
    if i == 2 {
        0
    } else {
        i + 1
    }
}

#[inline]
fn prev(i: usize) -> usize {
    if i == 0 {
        2
    } else {
        i - 1
    }
}

impl<'a> Delaunay<'a> {
    /// The ghost ring `pts[0..ghosts]` (a convex polygon, counter-clockwise) as a fan from
    /// vertex 0; real points are inserted with [`Delaunay::insert`].
    pub fn with_ring(pts: &'a [[f64; 2]], ghosts: usize, capacity: usize) -> Self {
        let n_tri = ghosts - 2;
        let mut tri = Vec::with_capacity(2 * capacity + ghosts);
        for g in 1..ghosts - 1 {
            let t = (g - 1) as u32;
            let v = [0, g as u32, g as u32 + 1];
            // Opposite 0: the ring edge g -> g+1; opposite g: the fan edge (g+1, 0), shared
            // with the next triangle; opposite g+1: the fan edge (0, g), the previous one.
            let after = if g + 1 < ghosts - 1 { t + 1 } else { NONE };
            let before = if g > 1 { t - 1 } else { NONE };
            tri.push(Tri {
                v,
                n: [NONE, after, before],
            });
        }
        debug_assert_eq!(tri.len(), n_tri);
        // The real points' box, and a grid of about two points per cell.
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for p in &pts[ghosts..] {
            lo = lo.min(p[0]).min(p[1]);
            hi = hi.max(p[0]).max(p[1]);
        }
        let grid_n = ((capacity as f64 / 2.0).sqrt() as usize).clamp(1, 4096);
        let span = hi - lo;
        let grid_scale = if span > 0.0 && span.is_finite() {
            grid_n as f64 / span
        } else {
            0.0
        };
        Delaunay {
            pts,
            tri,
            last: 0,
            stack: Vec::with_capacity(64),
            walk_rng: 0x9E37_79B9_7F4A_7C15,
            steps: 0,
            flips: 0,
            grid: vec![NONE; grid_n * grid_n],
            grid_n,
            grid_lo: if lo.is_finite() { lo } else { 0.0 },
            grid_scale,
        }
    }

    /// The grid cell of `p`.
    #[inline]
    fn cell(&self, p: [f64; 2]) -> usize {
        let n = self.grid_n;
        let q = |v: f64| (((v - self.grid_lo) * self.grid_scale) as usize).min(n - 1);
        q(p[1]) * n + q(p[0])
    }

    #[inline]
    fn p(&self, v: u32) -> [f64; 2] {
        self.pts[v as usize]
    }

    /// In `t`, the index of the edge whose neighbour is `of`.
    #[inline]
    fn index_of_nbr(&self, t: u32, of: u32) -> usize {
        let n = self.tri[t as usize].n;
        if n[0] == of {
            0
        } else if n[1] == of {
            1
        } else {
            2
        }
    }

    /// Redirects `t`'s pointer to `old` so that it points to `new` (nothing for `NONE`).
    #[inline]
    fn repoint(&mut self, t: u32, old: u32, new: u32) {
        if t != NONE {
            let i = self.index_of_nbr(t, old);
            self.tri[t as usize].n[i] = new;
        }
    }

    /// Locates `p` (in grid cell `cell`): the triangle holding it, and the index of the edge it
    /// lies on, if any. A visibility walk from the cell's last triangle (else the last triangle
    /// made); the first edge tried at each step is chosen at random (a fixed sequence), which
    /// makes the walk terminate on any triangulation, Delaunay or not.
    fn locate(
        &mut self,
        p: [f64; 2],
        cell: usize,
        point: u32,
    ) -> Result<(u32, Option<usize>), InsertError> {
        let g = self.grid[cell];
        let mut t = if g == NONE { self.last } else { g };
        // The triangle the walk came from: `p` is strictly inside the edge shared with it.
        let mut from = NONE;
        let mut steps = 0usize;
        'walk: loop {
            steps += 1;
            self.steps += 1;
            if steps > 4 * self.tri.len() + 16 {
                // Never seen; a plain scan is correct on any triangulation.
                return self.scan(p, point);
            }
            let v = self.tri[t as usize].v;
            let n = self.tri[t as usize].n;
            let q = [self.p(v[0]), self.p(v[1]), self.p(v[2])];
            self.walk_rng ^= self.walk_rng << 13;
            self.walk_rng ^= self.walk_rng >> 7;
            self.walk_rng ^= self.walk_rng << 17;
            let mut i = (self.walk_rng % 3) as usize;
            let mut on_edge = None;
            let mut zeros = 0;
            for _ in 0..3 {
                if n[i] != from || from == NONE {
                    let o = orient2d(c(q[next(i)]), c(q[prev(i)]), c(p));
                    if o < 0.0 {
                        if n[i] == NONE {
                            return Err(InsertError::Outside { point });
                        }
                        from = t;
                        t = n[i];
                        continue 'walk;
                    }
                    if o == 0.0 {
                        zeros += 1;
                        on_edge = Some(i);
                    }
                }
                i = next(i);
            }
            if zeros >= 2 {
                // On two edges: at their common vertex.
                let vertex = v.into_iter().find(|&x| self.p(x) == p).unwrap_or(v[0]);
                return Err(InsertError::Duplicate { point, vertex });
            }
            return Ok((t, on_edge));
        }
    }

    /// The triangle holding `p` by testing every triangle.
    fn scan(&self, p: [f64; 2], point: u32) -> Result<(u32, Option<usize>), InsertError> {
        for (t, v) in self.tri.iter().map(|x| x.v).enumerate() {
            let o = [0, 1, 2].map(|i| orient2d(c(self.p(v[next(i)])), c(self.p(v[prev(i)])), c(p)));
            if o.iter().all(|&x| x >= 0.0) {
                let zeros: Vec<usize> = (0..3).filter(|&i| o[i] == 0.0).collect();
                return match zeros[..] {
                    [] => Ok((t as u32, None)),
                    [i] => Ok((t as u32, Some(i))),
                    _ => Err(InsertError::Duplicate {
                        point,
                        vertex: v[3 - zeros[0] - zeros[1]],
                    }),
                };
            }
        }
        Err(InsertError::Outside { point })
    }

    /// Inserts vertex `k` (its position is `pts[k]`).
    pub fn insert(&mut self, k: u32) -> Result<(), InsertError> {
        let p = self.p(k);
        let c = self.cell(p);
        let (t, on_edge) = self.locate(p, c, k)?;
        match on_edge {
            None => self.split_triangle(t, k),
            Some(i) => self.split_edge(t, i, k),
        }
        self.legalize(k);
        self.grid[c] = self.last;
        Ok(())
    }

    /// `t = (a, b, c)` becomes `(k, b, c)`, `(k, c, a)`, `(k, a, b)`.
    fn split_triangle(&mut self, t: u32, k: u32) {
        let [a, b, cc] = self.tri[t as usize].v;
        let [na, nb, nc] = self.tri[t as usize].n;
        let t1 = self.tri.len() as u32;
        let t2 = t1 + 1;
        self.tri[t as usize].v = [k, b, cc];
        self.tri[t as usize].n = [na, t1, t2];
        self.tri.push(Tri {
            v: [k, cc, a],
            n: [nb, t2, t],
        });
        self.tri.push(Tri {
            v: [k, a, b],
            n: [nc, t, t1],
        });
        self.repoint(nb, t, t1);
        self.repoint(nc, t, t2);
        self.stack.extend([t, t1, t2]);
        self.last = t;
    }

    /// `k` lies on the edge of `t` opposite `tri[t][i]`: both triangles beside that edge are
    /// split in two.
    fn split_edge(&mut self, t: u32, i: usize, k: u32) {
        let v = self.tri[t as usize].v;
        let n = self.tri[t as usize].n;
        // t = (cc, a, b) with the edge a -> b.
        let (cc, a, b) = (v[i], v[next(i)], v[prev(i)]);
        let (u, n_a, n_b) = (n[i], n[next(i)], n[prev(i)]);
        // u = (d, b, a): every real point is strictly inside the ring, so u exists.
        let j = self.index_of_nbr(u, t);
        let w = self.tri[u as usize].v;
        let m = self.tri[u as usize].n;
        let d = w[j];
        // In u = (d, b, a): opposite b is the edge (a, d), opposite a the edge (d, b).
        let (m_b, m_a) = if w[next(j)] == b {
            (m[next(j)], m[prev(j)])
        } else {
            (m[prev(j)], m[next(j)])
        };
        let t2 = self.tri.len() as u32;
        let u2 = t2 + 1;
        // t1 = (k, cc, a), t2 = (k, b, cc), u1 = (k, d, b), u2 = (k, a, d).
        self.tri[t as usize].v = [k, cc, a];
        self.tri[t as usize].n = [n_b, u2, t2];
        self.tri[u as usize].v = [k, d, b];
        self.tri[u as usize].n = [m_a, t2, u2];
        self.tri.push(Tri {
            v: [k, b, cc],
            n: [n_a, t, u],
        });
        self.tri.push(Tri {
            v: [k, a, d],
            n: [m_b, u, t],
        });
        self.repoint(n_a, t, t2);
        self.repoint(m_b, u, u2);
        self.stack.extend([t, t2, u, u2]);
        self.last = t;
    }

    /// Lawson flips around the new vertex `k`: every triangle on the stack is `(k, b, c)`; if
    /// the vertex across `b -> c` lies strictly inside its circumcircle the edge is flipped.
    fn legalize(&mut self, k: u32) {
        let p = self.p(k);
        while let Some(t) = self.stack.pop() {
            let [_, b, cc] = self.tri[t as usize].v;
            let [nn, n_b, n_c] = self.tri[t as usize].n;
            if nn == NONE {
                continue;
            }
            let j = self.index_of_nbr(nn, t);
            let w = self.tri[nn as usize].v;
            let d = w[j];
            if incircle(c(p), c(self.p(b)), c(self.p(cc)), c(self.p(d))) <= 0.0 {
                continue;
            }
            // nn = (d, c, b): opposite c the edge (b, d), opposite b the edge (d, c).
            let m = self.tri[nn as usize].n;
            let (m_c, m_b) = (m[next(j)], m[prev(j)]);
            debug_assert_eq!(w[next(j)], cc);
            self.flips += 1;
            // t = (k, b, d), nn = (k, d, c).
            self.tri[t as usize].v = [k, b, d];
            self.tri[t as usize].n = [m_c, nn, n_c];
            self.tri[nn as usize].v = [k, d, cc];
            self.tri[nn as usize].n = [m_b, n_b, t];
            self.repoint(m_c, nn, t);
            self.repoint(n_b, t, nn);
            self.stack.push(t);
            self.stack.push(nn);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// Checks that `d` is a valid Delaunay triangulation of all its points: every triangle
    /// counter-clockwise, neighbours mutual, no vertex strictly inside a neighbour's
    /// circumcircle, and Euler's count for a convex hull of `hull` vertices.
    fn check(d: &Delaunay, hull: usize, what: &str) {
        let nv = d.pts.len();
        assert_eq!(d.tri.len(), 2 * nv - hull - 2, "{what}: triangle count");
        for (t, x) in d.tri.iter().enumerate() {
            let [a, b, cc] = x.v.map(|v| c(d.pts[v as usize]));
            assert!(
                orient2d(a, b, cc) > 0.0,
                "{what}: triangle {t} not counter-clockwise"
            );
            for i in 0..3 {
                let o = x.n[i];
                if o == NONE {
                    continue;
                }
                let back = d.tri[o as usize].n.iter().position(|&y| y == t as u32);
                let j = back.unwrap_or_else(|| panic!("{what}: {o} does not point back to {t}"));
                let across = c(d.pts[d.tri[o as usize].v[j] as usize]);
                assert!(
                    incircle(a, b, cc, across) <= 0.0,
                    "{what}: edge {i} of triangle {t} is not Delaunay"
                );
            }
        }
    }

    fn ring() -> Vec<[f64; 2]> {
        (0..64)
            .map(|g| {
                let a = 2.0 * PI * (g as f64 + 0.5) / 64.0;
                [14.0 * a.cos(), 14.0 * a.sin()]
            })
            .collect()
    }

    #[test]
    fn triangulations_are_delaunay_on_awkward_points() {
        let mut s = 0x2545_F491_4F6C_DD1Du64;
        let mut rnd = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let cases: Vec<(&str, Vec<[f64; 2]>)> = vec![
            (
                "random",
                (0..3000)
                    .map(|_| [rnd() * 2.0 - 1.0, rnd() * 2.0 - 1.0])
                    .collect(),
            ),
            // Cocircular everywhere, and points on existing edges.
            (
                "grid",
                (0..900)
                    .map(|k| [(k % 30) as f64 * 0.05 - 0.7, (k / 30) as f64 * 0.05 - 0.7])
                    .collect(),
            ),
            (
                "line",
                (0..500).map(|k| [k as f64 * 0.002 - 0.5, 0.25]).collect(),
            ),
            (
                "rings",
                (0..40)
                    .flat_map(|r| {
                        let n = 8 + 6 * r;
                        (0..n).map(move |k| {
                            let a = 2.0 * PI * k as f64 / n as f64;
                            let rad = 0.03 * (r + 1) as f64;
                            [rad * a.cos(), rad * a.sin()]
                        })
                    })
                    .collect(),
            ),
            (
                "cluster",
                (0..400)
                    .map(|_| [0.3 + 1e-9 * rnd(), -0.2 + 1e-9 * rnd()])
                    .collect(),
            ),
        ];
        for (what, mut pts) in cases {
            pts.sort_by(|a, b| a.partial_cmp(b).unwrap());
            pts.dedup();
            let mut all = ring();
            all.extend_from_slice(&pts);
            let mut d = Delaunay::with_ring(&all, 64, pts.len());
            for k in 64..all.len() {
                d.insert(k as u32).unwrap();
            }
            check(&d, 64, what);
        }
    }

    #[test]
    fn duplicates_and_outside_points_are_errors() {
        let mut all = ring();
        all.push([0.1, 0.2]);
        all.push([0.1, 0.2]);
        all.push([30.0, 0.0]);
        let mut d = Delaunay::with_ring(&all, 64, 3);
        d.insert(64).unwrap();
        assert_eq!(
            d.insert(65),
            Err(InsertError::Duplicate {
                point: 65,
                vertex: 64
            })
        );
        assert_eq!(d.insert(66), Err(InsertError::Outside { point: 66 }));
    }
}
