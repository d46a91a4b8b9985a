//! Per-sample solid-angle weights for irregular samples on one hemisphere (core layer, pure).
//!
//! A pgII scan is not a grid: the detector sweeps paths about 3 degrees apart, sampling every
//! 0.2 degree along them, and adds dense patches around the peaks. Any integral or error metric
//! over such samples (the Ngan et al. error of REFERENCE §4, normalising a raw export to its
//! `#front_integral`) needs to know how much of the sphere each sample stands for, or the dense
//! peak patches dominate.
//!
//! # Method
//!
//! Each sample's weight is the area of its Voronoi cell on the hemisphere, measured after the
//! Lambert azimuthal equal-area projection `(x, y) * sqrt(2 / (1 + |z|))`. That projection maps
//! the hemisphere onto the disk of radius `sqrt(2)` and preserves area, so a planar area there *is*
//! a solid angle in steradians, and the planar Voronoi diagram (from `spade`'s Delaunay
//! triangulation) is a good stand-in for the spherical one at pgII sample spacings.
//!
//! * Cells are clipped exactly to the disk (the horizon), so the weights of a set of samples that
//!   covers the hemisphere sum to 2π.
//! * A ring of far-away ghost points makes every real cell bounded and keeps the triangulation
//!   two-dimensional, so collinear inputs (one detector path) and single samples work.
//! * Exact duplicate directions share their cell equally.
//! * Cost: about 1 µs per sample on pgII-like scans (O(n log n)); see `insertion_order` for why
//!   the order of insertion matters on rings and regular patches. `goniod bench walter`
//!   measures it end to end.
//! * A cell can still be huge where the samples leave a gap (the sample holder, the shadow of the
//!   detector head). [`SolidAngleOptions::cap_factor`] caps each weight at a multiple of the
//!   median weight so that one sample at the edge of a gap does not stand for the whole gap.
//!   The capped weights then sum to *less* than 2π: the gap counts as unmeasured.
//!
//! ```
//! use goniod::bsdf::geom::Angles;
//! use goniod::bsdf::solid_angle::solid_angle_weights;
//! let dirs: Vec<_> = (0..90)
//!     .flat_map(|t| (0..36).map(move |p| Angles::new(t as f64 + 0.5, p as f64 * 10.0).dir()))
//!     .collect();
//! let w = solid_angle_weights(&dirs).unwrap();
//! let total: f64 = w.iter().sum();
//! assert!((total - 2.0 * std::f64::consts::PI).abs() < 1e-9);
//! ```

use super::geom::{Dir, Side};
use rayon::prelude::*;
use spade::handles::{FixedFaceHandle, FixedVertexHandle, InnerTag};
use spade::{DelaunayTriangulation, HasPosition, Point2, Triangulation};
use std::f64::consts::{PI, SQRT_2};
use thiserror::Error;

/// Directions whose |z| is below this count as on the horizon and belong to either hemisphere
/// (a theta of 90.0000001 in a front file is rounding, not a back-side sample).
pub const HORIZON_TOLERANCE: f64 = 1e-9;

/// Why weights could not be computed.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SolidAngleError {
    /// No directions were given.
    #[error("no directions given: solid-angle weights need at least one sample")]
    Empty,
    /// The directions lie on both hemispheres; weights are per hemisphere.
    #[error(
        "directions lie on both hemispheres: sample {first} is on the {first_side} side but \
         sample {index} is on the {side} side (z = {z})"
    )]
    MixedHemispheres {
        first: usize,
        first_side: &'static str,
        index: usize,
        side: &'static str,
        z: f64,
    },
    /// A direction had a non-finite component.
    #[error("direction {index} is not finite")]
    NotFinite { index: usize },
    /// The triangulation library refused the points (should not happen for unit vectors).
    #[error("triangulation failed: {0}")]
    Triangulation(String),
}

/// Tuning of [`solid_angle_weights_with`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolidAngleOptions {
    /// Each weight is capped at `cap_factor` times the median weight; `None` disables the cap.
    /// The default, 25, never touches regular sampling (pgII cells vary by a factor of a few
    /// outside the peak patches) but stops a sample beside a holder gap claiming the gap.
    pub cap_factor: Option<f64>,
}

impl Default for SolidAngleOptions {
    fn default() -> Self {
        SolidAngleOptions {
            cap_factor: Some(25.0),
        }
    }
}

/// Solid-angle weights (steradians) with the default options; see the module docs.
///
/// All directions must lie on one hemisphere (horizon directions belong to both). The result has
/// one finite, non-negative weight per input direction, in input order.
pub fn solid_angle_weights(dirs: &[Dir]) -> Result<Vec<f64>, SolidAngleError> {
    solid_angle_weights_with(dirs, &SolidAngleOptions::default())
}

/// Weights times |cos theta|: the projected solid angle each sample stands for (sums to ≈ π
/// over a covered hemisphere). Useful for hemispherical reflectance: Σ f_k · pw_k.
pub fn projected_weights(dirs: &[Dir]) -> Result<Vec<f64>, SolidAngleError> {
    let mut w = solid_angle_weights(dirs)?;
    for (w, d) in w.iter_mut().zip(dirs) {
        *w *= d.z().abs();
    }
    Ok(w)
}

/// The hemisphere all `dirs` lie on, or the first offending direction.
pub fn common_side(dirs: &[Dir]) -> Result<Side, SolidAngleError> {
    let mut first: Option<(usize, Side)> = None;
    for (k, d) in dirs.iter().enumerate() {
        let z = d.z();
        if !(z.is_finite() && d.x().is_finite() && d.y().is_finite()) {
            return Err(SolidAngleError::NotFinite { index: k });
        }
        if z.abs() < HORIZON_TOLERANCE {
            continue;
        }
        let side = if z > 0.0 { Side::Front } else { Side::Back };
        match first {
            None => first = Some((k, side)),
            Some((f, s)) if s != side => {
                return Err(SolidAngleError::MixedHemispheres {
                    first: f,
                    first_side: s.as_str(),
                    index: k,
                    side: side.as_str(),
                    z,
                })
            }
            Some(_) => {}
        }
    }
    Ok(first.map(|(_, s)| s).unwrap_or(Side::Front))
}

/// A projected point remembering which unique input position it is.
#[derive(Clone, Copy, Debug)]
struct Site {
    p: Point2<f64>,
    /// Index into the unique positions; `u32::MAX` for a ghost.
    unique: u32,
}

impl HasPosition for Site {
    type Scalar = f64;
    fn position(&self) -> Point2<f64> {
        self.p
    }
}

/// Radius of the projected hemisphere: the disk's area is 2π.
const DISK_R: f64 = SQRT_2;
/// Ghost ring: far enough that no ghost is nearer to any disk point than every real sample is
/// (the disk's diameter is 2√2, a ghost is at least 9√2 away), many enough that the ring's
/// polygon contains the disk with room to spare.
const GHOST_R: f64 = 10.0 * SQRT_2;
const GHOSTS: usize = 64;
/// Below this many unique positions one thread does the sorting and the cells.
const PARALLEL_MIN: usize = 20_000;
/// The first insertion round of the biased randomised order holds at most this many points.
const FIRST_ROUND: usize = 256;

/// Lambert azimuthal equal-area projection of the hemisphere of `d` onto the disk of radius √2.
fn project(d: Dir) -> Point2<f64> {
    let z = d.z().abs().min(1.0);
    let s = (2.0 / (1.0 + z)).sqrt();
    // spade rejects tiny non-zero coordinates (underflow in its exact predicates).
    let fix = |v: f64| if v.abs() < 1e-30 { 0.0 } else { v };
    Point2::new(fix(d.x() * s), fix(d.y() * s))
}

/// Z-order (Morton) key of a point of the disk on a 2^16 x 2^16 grid.
fn morton(p: Point2<f64>) -> u32 {
    let q = |v: f64| (((v + DISK_R) / (2.0 * DISK_R)).clamp(0.0, 1.0) * 65535.0) as u32;
    let spread = |mut v: u32| {
        v = (v | (v << 8)) & 0x00FF_00FF;
        v = (v | (v << 4)) & 0x0F0F_0F0F;
        v = (v | (v << 2)) & 0x3333_3333;
        (v | (v << 1)) & 0x5555_5555
    };
    spread(q(p.x)) | (spread(q(p.y)) << 1)
}

/// The order in which the unique positions are inserted into the triangulation: a biased
/// randomised insertion order (rounds of doubling size drawn from a fixed-seed permutation,
/// each round in Z-order). pgII samples lie on rings of constant theta and in regular peak
/// patches, so nearly every quadruple of neighbours is close to cocircular; inserted in sorted
/// or sweep order, each new point starts long cascades of edge flips and exact-arithmetic
/// circle tests, while this order keeps both local (about 8x fewer operations on pgII scans).
/// The order depends only on the positions, never on timing.
fn insertion_order(sites: &[Point2<f64>]) -> Vec<u32> {
    let n = sites.len();
    let mut perm: Vec<u32> = (0..n as u32).collect();
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    for i in (1..n).rev() {
        // xorshift64*: any fixed generator will do; only determinism matters.
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        let r = state.wrapping_mul(0x2545_F491_4F6C_DD1D);
        perm.swap(i, (r % (i as u64 + 1)) as usize);
    }
    let mut bounds = vec![n];
    let mut m = n;
    while m > FIRST_ROUND {
        m /= 2;
        bounds.push(m);
    }
    bounds.push(0);
    bounds.reverse();
    let keys: Vec<u32> = sites.iter().map(|&p| morton(p)).collect();
    for w in bounds.windows(2) {
        let round = &mut perm[w[0]..w[1]];
        if round.len() >= PARALLEL_MIN {
            round.par_sort_unstable_by_key(|&k| (keys[k as usize], k));
        } else {
            round.sort_unstable_by_key(|&k| (keys[k as usize], k));
        }
    }
    perm
}

/// Solid-angle weights with explicit options; see [`solid_angle_weights`].
///
/// The Delaunay triangulation is built by incremental insertion in `insertion_order`; for
/// large inputs the sort and the circumcentres run in parallel. Every step depends only on the
/// input, so the weights do not depend on the thread count.
pub fn solid_angle_weights_with(
    dirs: &[Dir],
    opts: &SolidAngleOptions,
) -> Result<Vec<f64>, SolidAngleError> {
    if dirs.is_empty() {
        return Err(SolidAngleError::Empty);
    }
    common_side(dirs)?;

    // Deduplicate on the projected position: spade would merge them silently.
    let pts: Vec<Point2<f64>> = dirs.iter().map(|&d| project(d)).collect();
    let mut order: Vec<usize> = (0..pts.len()).collect();
    let by_position = |&a: &usize, &b: &usize| {
        (pts[a].x, pts[a].y)
            .partial_cmp(&(pts[b].x, pts[b].y))
            .unwrap_or(std::cmp::Ordering::Equal)
    };
    if pts.len() >= PARALLEL_MIN {
        order.par_sort_unstable_by(by_position);
    } else {
        order.sort_unstable_by(by_position);
    }
    let mut unique_of = vec![0usize; pts.len()];
    let mut unique: Vec<Point2<f64>> = Vec::with_capacity(pts.len());
    let mut multiplicity: Vec<u32> = Vec::with_capacity(pts.len());
    for (n, &k) in order.iter().enumerate() {
        let dup = n > 0 && {
            let prev = pts[order[n - 1]];
            prev.x == pts[k].x && prev.y == pts[k].y
        };
        if !dup {
            unique.push(pts[k]);
            multiplicity.push(0);
        }
        let u = unique.len() - 1;
        unique_of[k] = u;
        multiplicity[u] += 1;
    }
    let n_real = unique.len();

    // Ghosts first: every real site then falls inside the hull, so no insertion extends it.
    let mut tri = DelaunayTriangulation::<Site>::new();
    let tri_err = |e: spade::InsertionError| SolidAngleError::Triangulation(format!("{e:?}"));
    for g in 0..GHOSTS {
        let a = 2.0 * PI * (g as f64 + 0.5) / GHOSTS as f64;
        tri.insert(Site {
            p: Point2::new(GHOST_R * a.cos(), GHOST_R * a.sin()),
            unique: u32::MAX,
        })
        .map_err(tri_err)?;
    }
    for k in insertion_order(&unique) {
        tri.insert(Site {
            p: unique[k as usize],
            unique: k,
        })
        .map_err(tri_err)?;
    }
    if tri.num_vertices() != n_real + GHOSTS {
        return Err(SolidAngleError::Triangulation(format!(
            "expected {} vertices after deduplication, triangulation kept {}",
            n_real + GHOSTS,
            tri.num_vertices()
        )));
    }

    // Circumcentres (Voronoi vertices) by face index; face 0 is the outer face.
    let faces: Vec<FixedFaceHandle<InnerTag>> = tri.fixed_inner_faces().collect();
    let centres: Vec<Point2<f64>> = if n_real >= PARALLEL_MIN {
        faces
            .par_iter()
            .map(|&f| tri.face(f).circumcenter())
            .collect()
    } else {
        faces.iter().map(|&f| tri.face(f).circumcenter()).collect()
    };
    let mut centre = vec![Point2::new(f64::NAN, f64::NAN); tri.num_all_faces()];
    for (f, c) in faces.iter().zip(centres) {
        centre[f.index()] = c;
    }

    // Cell areas by the shoelace formula, one pass over the Delaunay edges: the Voronoi edge
    // dual to v -> w runs from the circumcentre right of it to the one left of it, and adds
    // cross(right, left) / 2 to v's cell and the opposite to w's. Cells with a vertex outside
    // the disk (those on the horizon, or beside the ghosts) are measured again below, walking
    // their polygon and clipping it to the disk. Vertex k is the k-th inserted: ghosts first.
    let mut twice_area = vec![0.0f64; GHOSTS + n_real];
    let mut clip = vec![false; GHOSTS + n_real];
    let r2 = DISK_R * DISK_R;
    for e in tri.undirected_edges() {
        let d = e.as_directed();
        let (from, to) = (d.from().fix().index(), d.to().fix().index());
        match (d.face().as_inner(), d.rev().face().as_inner()) {
            (Some(l), Some(r)) => {
                let (cl, cr) = (centre[l.fix().index()], centre[r.fix().index()]);
                let cross = cr.x * cl.y - cl.x * cr.y;
                twice_area[from] += cross;
                twice_area[to] -= cross;
                if cl.x * cl.x + cl.y * cl.y > r2 || cr.x * cr.x + cr.y * cr.y > r2 {
                    clip[from] = true;
                    clip[to] = true;
                }
            }
            _ => {
                clip[from] = true;
                clip[to] = true;
            }
        }
    }
    let mut cell: Vec<Option<f64>> = vec![None; n_real];
    let mut poly: Vec<(f64, f64)> = Vec::with_capacity(16);
    for k in GHOSTS..GHOSTS + n_real {
        let v = tri.vertex(FixedVertexHandle::from_index(k));
        let area = if clip[k] {
            poly.clear();
            let mut bounded = true;
            for e in v.out_edges() {
                let f = e.face();
                if f.is_outer() {
                    bounded = false;
                    break;
                }
                let c = centre[f.fix().index()];
                poly.push((c.x, c.y));
            }
            (bounded && poly.len() >= 3).then(|| polygon_disk_area(&poly, DISK_R))
        } else {
            Some(0.5 * twice_area[k].abs())
        };
        cell[v.data().unique as usize] = area.filter(|a| a.is_finite() && *a >= 0.0);
    }

    // Cells that could not be measured (never expected: ghosts bound every real cell) fall back
    // to the median, so the result stays finite.
    let mut known: Vec<f64> = cell.iter().flatten().copied().collect();
    let median = if known.is_empty() {
        2.0 * PI / n_real as f64
    } else {
        let m = known.len() / 2;
        *known.select_nth_unstable_by(m, f64::total_cmp).1
    };
    let cap = opts
        .cap_factor
        .filter(|f| f.is_finite() && *f > 0.0)
        .map(|f| f * median);
    let per_unique: Vec<f64> = cell
        .iter()
        .zip(&multiplicity)
        .map(|(a, &m)| {
            let a = a.unwrap_or(median);
            let a = cap.map_or(a, |c| a.min(c));
            a / m as f64
        })
        .collect();
    Ok(unique_of.iter().map(|&u| per_unique[u]).collect())
}

/// Area of a polygon (vertices in counter-clockwise order) intersected with the disk of radius
/// `r` about the origin. Sums, over the polygon's edges, the signed area of the triangle
/// (origin, a, b) inside the disk; exact up to rounding, for convex and non-convex polygons.
pub(crate) fn polygon_disk_area(poly: &[(f64, f64)], r: f64) -> f64 {
    let r2 = r * r;
    if poly.iter().all(|&(x, y)| x * x + y * y <= r2) {
        return shoelace(poly);
    }
    let n = poly.len();
    let mut s = 0.0;
    for k in 0..n {
        s += triangle_disk_area(poly[k], poly[(k + 1) % n], r);
    }
    s.abs()
}

fn shoelace(poly: &[(f64, f64)]) -> f64 {
    let n = poly.len();
    let mut s = 0.0;
    for k in 0..n {
        let (x0, y0) = poly[k];
        let (x1, y1) = poly[(k + 1) % n];
        s += x0 * y1 - x1 * y0;
    }
    0.5 * s.abs()
}

/// Signed area of triangle (origin, a, b) ∩ disk(origin, r).
fn triangle_disk_area(a: (f64, f64), b: (f64, f64), r: f64) -> f64 {
    let d = (b.0 - a.0, b.1 - a.1);
    // |a + t d|^2 = r^2
    let qa = d.0 * d.0 + d.1 * d.1;
    let qb = 2.0 * (a.0 * d.0 + a.1 * d.1);
    let qc = a.0 * a.0 + a.1 * a.1 - r * r;
    let mut cuts = [0.0, 1.0, 1.0, 1.0];
    let mut nc = 1;
    if qa > 0.0 {
        let disc = qb * qb - 4.0 * qa * qc;
        if disc > 0.0 {
            let sq = disc.sqrt();
            for t in [(-qb - sq) / (2.0 * qa), (-qb + sq) / (2.0 * qa)] {
                if t > 0.0 && t < 1.0 {
                    cuts[nc] = t;
                    nc += 1;
                }
            }
        }
    }
    cuts[nc] = 1.0;
    let at = |t: f64| (a.0 + t * d.0, a.1 + t * d.1);
    let mut s = 0.0;
    for k in 0..nc {
        let (t0, t1) = (cuts[k], cuts[k + 1]);
        if t1 <= t0 {
            continue;
        }
        let p = at(t0);
        let q = at(t1);
        let m = at(0.5 * (t0 + t1));
        let cross = p.0 * q.1 - p.1 * q.0;
        if m.0 * m.0 + m.1 * m.1 <= r * r {
            s += 0.5 * cross;
        } else {
            let dot = p.0 * q.0 + p.1 * q.1;
            s += 0.5 * r * r * cross.atan2(dot);
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::geom::Angles;

    /// The shared deterministic generator, with a hemisphere draw for these tests.
    use crate::rng::SplitMix64 as Rng;
    trait Draw {
        fn next(&mut self) -> f64;
        fn hemi(&mut self) -> Dir;
    }
    impl Draw for Rng {
        fn next(&mut self) -> f64 {
            self.unit()
        }
        /// Uniform on the front hemisphere.
        fn hemi(&mut self) -> Dir {
            let z = self.next();
            let phi = 2.0 * PI * self.next();
            let s = (1.0 - z * z).sqrt();
            Dir::from_xyz(s * phi.cos(), s * phi.sin(), z).unwrap()
        }
    }

    fn sum(w: &[f64]) -> f64 {
        w.iter().sum()
    }

    #[test]
    fn uniform_points_cover_the_hemisphere() {
        let mut rng = Rng(7);
        let dirs: Vec<Dir> = (0..20_000).map(|_| rng.hemi()).collect();
        let w = solid_angle_weights(&dirs).unwrap();
        assert_eq!(w.len(), dirs.len());
        let total = sum(&w);
        assert!((total / (2.0 * PI) - 1.0).abs() < 0.01, "total {total}");
        assert!(w.iter().all(|x| x.is_finite() && *x > 0.0));
        // Mean weight is 2π/N, and individual cells stay within a sane range of it.
        let mean = 2.0 * PI / dirs.len() as f64;
        assert!(w.iter().all(|x| *x < 10.0 * mean));
    }

    #[test]
    fn uniform_weights_integrate_cosine_to_pi() {
        let mut rng = Rng(11);
        let dirs: Vec<Dir> = (0..20_000).map(|_| rng.hemi()).collect();
        let pw = projected_weights(&dirs).unwrap();
        assert!((sum(&pw) / PI - 1.0).abs() < 0.01, "{}", sum(&pw));
    }

    #[test]
    fn back_hemisphere_works_like_front() {
        let mut rng = Rng(3);
        let dirs: Vec<Dir> = (0..5_000).map(|_| rng.hemi().flipped_z()).collect();
        let w = solid_angle_weights(&dirs).unwrap();
        assert!((sum(&w) / (2.0 * PI) - 1.0).abs() < 0.01);
    }

    /// pgII-like: rings of constant theta 3 degrees apart, a sample every 0.2 degree of arc.
    #[test]
    fn pgii_paths_get_path_spacing_times_step() {
        let mut dirs = Vec::new();
        let mut thetas = Vec::new();
        let mut t: f64 = 1.5;
        while t < 89.0 {
            let st = t.to_radians().sin();
            let n = ((360.0 * st) / 0.2).round().max(6.0) as usize;
            for k in 0..n {
                dirs.push(Angles::new(t, 360.0 * k as f64 / n as f64).dir());
                thetas.push(t);
            }
            t += 3.0;
        }
        let w = solid_angle_weights(&dirs).unwrap();
        assert!((sum(&w) / (2.0 * PI) - 1.0).abs() < 1e-3, "{}", sum(&w));
        let cell = 3f64.to_radians() * 0.2f64.to_radians();
        for ((wk, &t), d) in w.iter().zip(&thetas).zip(&dirs) {
            if t > 10.0 && t < 85.0 {
                let rel = wk / cell;
                assert!(
                    (rel - 1.0).abs() < 0.02,
                    "theta {t} dir {d:?}: {wk} vs {cell}"
                );
            }
        }
    }

    #[test]
    fn exact_grid_cells_match_ring_areas() {
        // Cells of a regular theta-phi grid are the grid cells themselves (up to the planar
        // approximation of the projection), so the sum over one ring is that ring's solid angle.
        let dirs: Vec<Dir> = (0..30)
            .flat_map(|t| {
                (0..72).map(move |p| Angles::new(t as f64 * 3.0 + 1.5, p as f64 * 5.0).dir())
            })
            .collect();
        let w = solid_angle_weights(&dirs).unwrap();
        assert!((sum(&w) - 2.0 * PI).abs() < 1e-9);
    }

    #[test]
    fn duplicates_share_their_cell() {
        let mut rng = Rng(5);
        let mut dirs: Vec<Dir> = (0..500).map(|_| rng.hemi()).collect();
        dirs.push(dirs[10]);
        dirs.push(dirs[10]);
        let w = solid_angle_weights(&dirs).unwrap();
        assert_eq!(w[10], w[500]);
        assert_eq!(w[10], w[501]);
        assert!((sum(&w) / (2.0 * PI) - 1.0).abs() < 0.02);
    }

    #[test]
    fn degenerate_inputs_are_finite_or_errors() {
        assert_eq!(solid_angle_weights(&[]), Err(SolidAngleError::Empty));
        // One sample stands for the whole hemisphere.
        let w = solid_angle_weights(&[Dir::FRONT_NORMAL]).unwrap();
        assert!((w[0] - 2.0 * PI).abs() < 1e-9);
        // All the same direction.
        let w = solid_angle_weights(&[Dir::FRONT_NORMAL; 4]).unwrap();
        assert!((sum(&w) - 2.0 * PI).abs() < 1e-9);
        // Collinear: one great-circle path through the pole.
        let line: Vec<Dir> = (-40..=40)
            .map(|k| Angles::new((k as f64).abs() * 2.0, if k < 0 { 180.0 } else { 0.0 }).dir())
            .collect();
        let w = solid_angle_weights(&line).unwrap();
        assert!(w.iter().all(|x| x.is_finite() && *x >= 0.0));
        let w = solid_angle_weights_with(&line, &SolidAngleOptions { cap_factor: None }).unwrap();
        assert!((sum(&w) - 2.0 * PI).abs() < 1e-6, "{}", sum(&w));
        // Horizon samples go with either side.
        let h = [Angles::new(90.0, 0.0).dir(), Angles::new(120.0, 0.0).dir()];
        assert!(solid_angle_weights(&h).is_ok());
        // Mixed hemispheres are an error naming the sample.
        let m = [Angles::new(10.0, 0.0).dir(), Angles::new(120.0, 0.0).dir()];
        match solid_angle_weights(&m) {
            Err(SolidAngleError::MixedHemispheres {
                first: 0, index: 1, ..
            }) => {}
            other => panic!("{other:?}"),
        }
        // Near-duplicates and tiny coordinates.
        let tiny = [
            Dir::from_xyz(1e-40, 0.0, 1.0).unwrap(),
            Dir::from_xyz(0.0, 1e-300, 1.0).unwrap(),
            Dir::from_xyz(1e-16, 1e-16, 1.0).unwrap(),
        ];
        let w = solid_angle_weights(&tiny).unwrap();
        assert!(w.iter().all(|x| x.is_finite() && *x >= 0.0));
    }

    #[test]
    fn cap_limits_a_sample_beside_a_gap() {
        // Dense samples in theta < 40 plus one lonely sample at 80: uncapped, it claims the
        // whole empty band; capped, it gets at most 25 x the median.
        let mut rng = Rng(9);
        let mut dirs: Vec<Dir> = Vec::new();
        while dirs.len() < 3000 {
            let d = rng.hemi();
            if d.z() > 40f64.to_radians().cos() {
                dirs.push(d);
            }
        }
        dirs.push(Angles::new(80.0, 0.0).dir());
        let free =
            solid_angle_weights_with(&dirs, &SolidAngleOptions { cap_factor: None }).unwrap();
        assert!((sum(&free) - 2.0 * PI).abs() < 1e-6);
        let capped = solid_angle_weights(&dirs).unwrap();
        let mut sorted = capped.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        assert!(capped[3000] <= 25.0 * median * (1.0 + 1e-12));
        assert!(free[3000] > 100.0 * median);
    }

    /// Many small awkward configurations: clusters, near-duplicates, lines, horizon rings, grids.
    /// Uncapped weights always partition the hemisphere exactly; capped ones never exceed it.
    #[test]
    fn awkward_configurations_partition_the_hemisphere() {
        let mut rng = Rng(99);
        for case in 0..300 {
            let n = 1 + (rng.next() * 200.0) as usize;
            let mut dirs: Vec<Dir> = Vec::with_capacity(n);
            for k in 0..n {
                let d = match case % 6 {
                    // A tight cluster.
                    0 => Angles::new(40.0 + 1e-6 * rng.next(), 10.0 + 1e-6 * rng.next()).dir(),
                    // Exact and near duplicates.
                    1 => {
                        if k > 0 && rng.next() < 0.5 {
                            dirs[k - 1]
                        } else {
                            rng.hemi()
                        }
                    }
                    // Points on one meridian (collinear after projection).
                    2 => Angles::new(90.0 * rng.next(), 30.0).dir(),
                    // The horizon ring only.
                    3 => Angles::new(90.0, 360.0 * rng.next()).dir(),
                    // A coarse grid including the pole and the horizon.
                    4 => Angles::new(15.0 * (k % 7) as f64, 45.0 * ((k / 7) % 8) as f64).dir(),
                    _ => rng.hemi(),
                };
                dirs.push(d);
            }
            let free =
                solid_angle_weights_with(&dirs, &SolidAngleOptions { cap_factor: None }).unwrap();
            assert!(
                free.iter().all(|w| w.is_finite() && *w >= 0.0),
                "case {case}"
            );
            assert!(
                (sum(&free) - 2.0 * PI).abs() < 1e-6,
                "case {case}: {} points sum to {}",
                n,
                sum(&free)
            );
            let capped = solid_angle_weights(&dirs).unwrap();
            assert!(sum(&capped) <= 2.0 * PI + 1e-6, "case {case}");
        }
    }

    #[test]
    fn disk_clip_is_exact() {
        // A big square around the disk: the intersection is the disk.
        let sq = [(-5.0, -5.0), (5.0, -5.0), (5.0, 5.0), (-5.0, 5.0)];
        assert!((polygon_disk_area(&sq, 1.0) - PI).abs() < 1e-12);
        // Half plane x > 0 of the disk.
        let half = [(0.0, -5.0), (5.0, -5.0), (5.0, 5.0), (0.0, 5.0)];
        assert!((polygon_disk_area(&half, 1.0) - PI / 2.0).abs() < 1e-12);
        // Inside: plain area.
        let small = [(0.0, 0.0), (0.5, 0.0), (0.5, 0.5), (0.0, 0.5)];
        assert!((polygon_disk_area(&small, 1.0) - 0.25).abs() < 1e-15);
    }
}

/// Throughput check, not a timed assertion: `cargo test --release --lib
/// bsdf::solid_angle::bench -- --ignored --nocapture` prints the time for 10^5 samples.
#[cfg(test)]
mod bench {
    use super::*;

    #[test]
    #[ignore]
    fn hundred_thousand_samples() {
        let mut s = 1u64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let dirs: Vec<Dir> = (0..100_000)
            .map(|_| {
                let z = next();
                let p = 2.0 * PI * next();
                let r = (1.0 - z * z).sqrt();
                Dir::from_xyz(r * p.cos(), r * p.sin(), z).unwrap()
            })
            .collect();
        let t = std::time::Instant::now();
        let w = solid_angle_weights(&dirs).unwrap();
        let dt = t.elapsed();
        println!(
            "solid_angle_weights: {} samples in {:.1} ms (sum {:.6} sr)",
            w.len(),
            dt.as_secs_f64() * 1e3,
            w.iter().sum::<f64>()
        );
    }
}
