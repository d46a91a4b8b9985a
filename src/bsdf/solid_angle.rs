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
//! a solid angle in steradians, and the planar Voronoi diagram (dual of a Delaunay
//! triangulation built here, `delaunay`) is a good stand-in for the spherical one at pgII
//! sample spacings.
//!
//! * Cells are clipped exactly to the disk (the horizon), so the weights of a set of samples that
//!   covers the hemisphere sum to 2π.
//! * A ring of far-away ghost points makes every real cell bounded and keeps the triangulation
//!   two-dimensional, so collinear inputs (one detector path) and single samples work.
//! * Exact duplicate directions share their cell equally.
//! * Cost: O(n log n), about 0.5 µs per sample on pgII-like scans, nearly all of it the
//!   triangulation (`cargo test --release --lib bsdf::solid_angle::bench -- --ignored
//!   --nocapture` prints it by phase); see `insertion_order` for why the order of insertion
//!   matters on rings and regular patches. `goniod bench walter` measures it end to end.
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

mod delaunay;
use delaunay::{Delaunay, InsertError, NONE};

/// Radius of the projected hemisphere: the disk's area is 2π.
const DISK_R: f64 = SQRT_2;
/// Ghost ring: far enough that no ghost is nearer to any disk point than every real sample is
/// (the disk's diameter is 2√2, a ghost is at least 9√2 away), many enough that the ring's
/// polygon contains the disk with room to spare.
const GHOST_R: f64 = 10.0 * SQRT_2;
const GHOSTS: usize = 64;
/// Below this many unique positions one thread computes the circumcentres.
const PARALLEL_MIN: usize = 20_000;
/// The first insertion round of the biased randomised order holds about this many points.
const FIRST_ROUND: usize = 256;

/// Lambert azimuthal equal-area projection of the hemisphere of `d` onto the disk of radius √2.
fn project(d: Dir) -> [f64; 2] {
    let z = d.z().abs().min(1.0);
    let s = (2.0 / (1.0 + z)).sqrt();
    // Tiny non-zero coordinates would underflow in the exact predicates' error bounds.
    let fix = |v: f64| if v.abs() < 1e-30 { 0.0 } else { v };
    [fix(d.x() * s), fix(d.y() * s)]
}

/// Z-order (Morton) key of a point of the disk on a 2^16 x 2^16 grid.
fn morton(p: [f64; 2]) -> u32 {
    let q = |v: f64| (((v + DISK_R) / (2.0 * DISK_R)).clamp(0.0, 1.0) * 65535.0) as u32;
    let spread = |mut v: u32| {
        v = (v | (v << 8)) & 0x00FF_00FF;
        v = (v | (v << 4)) & 0x0F0F_0F0F;
        v = (v | (v << 2)) & 0x3333_3333;
        (v | (v << 1)) & 0x5555_5555
    };
    spread(q(p[0])) | (spread(q(p[1])) << 1)
}

/// The unique projected positions in Z-order, which unique position each input is, and how
/// many inputs share each. One sort by (Z-order key, input index) serves both the
/// deduplication (exact duplicates share a key) and the locality of the insertion order.
struct Unique {
    pts: Vec<[f64; 2]>,
    of: Vec<u32>,
    multiplicity: Vec<u32>,
}

fn unique_positions(pts: &[[f64; 2]]) -> Unique {
    let mut keys: Vec<(u32, u32)> = pts
        .iter()
        .enumerate()
        .map(|(k, &p)| (morton(p), k as u32))
        .collect();
    crate::sort::radix_sort(&mut keys);
    let mut u = Unique {
        pts: Vec::with_capacity(pts.len()),
        of: vec![0; pts.len()],
        multiplicity: Vec::with_capacity(pts.len()),
    };
    let by_position = |a: &(u32, u32), b: &(u32, u32)| {
        let (p, q) = (pts[a.1 as usize], pts[b.1 as usize]);
        p[0].total_cmp(&q[0])
            .then(p[1].total_cmp(&q[1]))
            .then(a.1.cmp(&b.1))
    };
    let mut start = 0;
    while start < keys.len() {
        let mut end = start + 1;
        while end < keys.len() && keys[end].0 == keys[start].0 {
            end += 1;
        }
        // Points sharing a grid cell: in position order, so equal positions are adjacent.
        let run = &mut keys[start..end];
        if run.len() > 1 {
            run.sort_unstable_by(by_position);
        }
        let mut prev: Option<[f64; 2]> = None;
        for &(_, k) in run.iter() {
            let p = pts[k as usize];
            // `==`, not bits: 0.0 and -0.0 are one position.
            if prev != Some(p) {
                u.pts.push(p);
                u.multiplicity.push(0);
                prev = Some(p);
            }
            let last = u.pts.len() - 1;
            u.of[k as usize] = last as u32;
            u.multiplicity[last] += 1;
        }
        start = end;
    }
    u
}

/// The order in which the unique positions (given in Z-order) are inserted: a biased
/// randomised insertion order, rounds of doubling size, each round in Z-order. pgII samples
/// lie on rings of constant theta and in regular peak patches, so nearly every quadruple of
/// neighbours is close to cocircular; inserted in sorted or sweep order, each new point
/// starts long cascades of edge flips and exact circle tests, while this order keeps both
/// local. A position's round comes from a fixed hash of its rank (round r from the end with
/// probability 2^-(r+1)), and one stable counting pass keeps the Z-order within rounds. The
/// order depends only on the positions, never on timing.
fn insertion_order(n: usize) -> Vec<u32> {
    let mut rounds = 0u32;
    while (n >> rounds) > FIRST_ROUND {
        rounds += 1;
    }
    let level = |k: usize| {
        // splitmix64 finaliser of the rank.
        let mut z = (k as u64).wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        z.trailing_zeros().min(rounds)
    };
    let levels: Vec<u32> = (0..n).map(level).collect();
    // Highest level first.
    let mut count = vec![0usize; rounds as usize + 2];
    for &l in &levels {
        count[(rounds - l) as usize + 1] += 1;
    }
    for r in 1..count.len() {
        count[r] += count[r - 1];
    }
    let mut order = vec![0u32; n];
    for (k, &l) in levels.iter().enumerate() {
        let slot = &mut count[(rounds - l) as usize];
        order[*slot] = k as u32;
        *slot += 1;
    }
    order
}

/// Solid-angle weights with explicit options; see [`solid_angle_weights`].
///
/// The Delaunay triangulation is built by incremental insertion in `insertion_order`; for
/// large inputs the circumcentres are computed in parallel. Every step depends only on the
/// input, so the weights do not depend on the thread count.
pub fn solid_angle_weights_with(
    dirs: &[Dir],
    opts: &SolidAngleOptions,
) -> Result<Vec<f64>, SolidAngleError> {
    if dirs.is_empty() {
        return Err(SolidAngleError::Empty);
    }
    common_side(dirs)?;
    if dirs.len() >= u32::MAX as usize - GHOSTS {
        return Err(SolidAngleError::Triangulation(format!(
            "{} directions are more than one set can hold",
            dirs.len()
        )));
    }

    // Deduplicate on the projected position: each unique position is one Voronoi site.
    let pts: Vec<[f64; 2]> = dirs.iter().map(|&d| project(d)).collect();
    let unique = unique_positions(&pts);
    drop(pts);
    let n_real = unique.pts.len();

    // Vertices: the ghosts, then the unique positions (vertex GHOSTS + u is position u).
    // Ghosts first: every real site then falls inside their ring, so no insertion extends it.
    let mut verts: Vec<[f64; 2]> = Vec::with_capacity(GHOSTS + n_real);
    for g in 0..GHOSTS {
        let a = 2.0 * PI * (g as f64 + 0.5) / GHOSTS as f64;
        verts.push([GHOST_R * a.cos(), GHOST_R * a.sin()]);
    }
    verts.extend_from_slice(&unique.pts);
    let tri = triangulate(&verts, n_real)?;

    // Circumcentres (Voronoi vertices) by triangle.
    let circumcentre = |t: &delaunay::Tri| {
        let [a, b, c] = t.v.map(|v| verts[v as usize]);
        circumcenter(a, b, c)
    };
    let centre: Vec<[f64; 2]> = if n_real >= PARALLEL_MIN {
        tri.tri.par_iter().map(circumcentre).collect()
    } else {
        tri.tri.iter().map(circumcentre).collect()
    };
    let cell = cell_areas(&tri.tri, &centre, n_real);
    Ok(weights_of_cells(&cell, &unique, opts))
}

/// The Delaunay triangulation of `verts` (the ghost ring, then `n_real` unique positions).
fn triangulate(verts: &[[f64; 2]], n_real: usize) -> Result<Delaunay<'_>, SolidAngleError> {
    let mut tri = Delaunay::with_ring(verts, GHOSTS, n_real);
    for u in insertion_order(n_real) {
        tri.insert(GHOSTS as u32 + u).map_err(|e| {
            SolidAngleError::Triangulation(match e {
                InsertError::Duplicate { point, vertex } => format!(
                    "position {} coincides with vertex {vertex} after deduplication",
                    point as usize - GHOSTS
                ),
                InsertError::Outside { point } => format!(
                    "position {} lies outside the ghost ring",
                    point as usize - GHOSTS
                ),
            })
        })?;
    }
    Ok(tri)
}

/// Each real site's Voronoi cell area inside the disk, `None` where it could not be measured.
///
/// Cell areas by the shoelace formula, one pass over the Delaunay edges: the Voronoi edge
/// dual to v -> w runs from the circumcentre right of it to the one left of it, and adds
/// cross(right, left) / 2 to v's cell and the opposite to w's. Cells with a vertex outside
/// the disk (those on the horizon, or beside the ghosts) are measured again, walking their
/// polygon and clipping it to the disk.
fn cell_areas(tris: &[delaunay::Tri], centre: &[[f64; 2]], n_real: usize) -> Vec<Option<f64>> {
    let nv = GHOSTS + n_real;
    let mut twice_area = vec![0.0f64; nv];
    let mut clip = vec![false; nv];
    // One triangle at each vertex, for the walks around clipped cells.
    let mut at = vec![NONE; nv];
    let r2 = DISK_R * DISK_R;
    for (t, &delaunay::Tri { v, n }) in tris.iter().enumerate() {
        let cl = centre[t];
        let outside_l = cl[0] * cl[0] + cl[1] * cl[1] > r2;
        for i in 0..3 {
            let (from, to) = (v[(i + 1) % 3] as usize, v[(i + 2) % 3] as usize);
            at[from] = t as u32;
            let o = n[i];
            if o == NONE {
                clip[from] = true;
                clip[to] = true;
                continue;
            }
            if (o as usize) < t {
                continue;
            }
            // t is left of from -> to (counter-clockwise), o right of it.
            let cr = centre[o as usize];
            let cross = cr[0] * cl[1] - cl[0] * cr[1];
            twice_area[from] += cross;
            twice_area[to] -= cross;
            if outside_l || cr[0] * cr[0] + cr[1] * cr[1] > r2 {
                clip[from] = true;
                clip[to] = true;
            }
        }
    }
    let mut poly: Vec<(f64, f64)> = Vec::with_capacity(16);
    (GHOSTS..nv)
        .map(|k| {
            let area = if clip[k] {
                clipped_area(k, at[k], tris, centre, &mut poly)
            } else {
                Some(0.5 * twice_area[k].abs())
            };
            area.filter(|a| a.is_finite() && *a >= 0.0)
        })
        .collect()
}

/// The area inside the disk of vertex `k`'s cell, walking the triangles around `k`
/// counter-clockwise from `start`: in (k, a, b) the next one shares the edge (k, b), opposite
/// a. `None` for a cell that is not closed.
fn clipped_area(
    k: usize,
    start: u32,
    tris: &[delaunay::Tri],
    centre: &[[f64; 2]],
    poly: &mut Vec<(f64, f64)>,
) -> Option<f64> {
    poly.clear();
    let mut t = start;
    let mut bounded = start != NONE;
    while bounded {
        let c = centre[t as usize];
        poly.push((c[0], c[1]));
        let v = tris[t as usize].v;
        let i = v.iter().position(|&x| x as usize == k).unwrap_or(0);
        t = tris[t as usize].n[(i + 1) % 3];
        if t == NONE || poly.len() > tris.len() {
            bounded = false;
        } else if t == start {
            break;
        }
    }
    (bounded && poly.len() >= 3).then(|| polygon_disk_area(poly, DISK_R))
}

/// Each input direction's weight: its unique position's cell shared among the directions at
/// that position, capped at `cap_factor` times the median cell. Cells that could not be
/// measured (never expected: ghosts bound every real cell) fall back to the median, so the
/// result stays finite.
fn weights_of_cells(cell: &[Option<f64>], unique: &Unique, opts: &SolidAngleOptions) -> Vec<f64> {
    let n_real = unique.pts.len();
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
        .zip(&unique.multiplicity)
        .map(|(a, &m)| {
            let a = a.unwrap_or(median);
            let a = cap.map_or(a, |c| a.min(c));
            a / m as f64
        })
        .collect();
    unique.of.iter().map(|&u| per_unique[u as usize]).collect()
}

/// Circumcentre of the triangle (a, b, c), computed relative to `a`.
fn circumcenter(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> [f64; 2] {
    let (bx, by) = (b[0] - a[0], b[1] - a[1]);
    let (cx, cy) = (c[0] - a[0], c[1] - a[1]);
    let d = 2.0 * (bx * cy - cx * by);
    let (lb, lc) = (bx * bx + by * by, cx * cx + cy * cy);
    let inv = 1.0 / d;
    let x = (lb * cy - lc * by) * inv;
    let y = (-lb * cx + lc * bx) * inv;
    [x + a[0], y + a[1]]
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
    fn insertion_order_is_a_permutation_in_rounds() {
        for n in [0, 1, 300, 10_000] {
            let order = insertion_order(n);
            let mut seen = vec![false; n];
            for &k in &order {
                assert!(!seen[k as usize]);
                seen[k as usize] = true;
            }
            assert!(seen.iter().all(|&s| s), "n = {n}");
        }
        // The last round (half the points, in Z-order rank) is increasing.
        let order = insertion_order(10_000);
        let last = &order[order.len() * 3 / 5..];
        assert!(last.windows(2).all(|w| w[0] < w[1]));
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

    /// pgII-like rings (3 degree paths, `along` degree steps) plus a regular 0.1 degree peak
    /// patch; prints the time of each phase and the walk steps and flips per point.
    #[test]
    #[ignore]
    fn pgii_rings_by_phase() {
        use crate::bsdf::geom::Angles;
        for along in [0.2, 0.07] {
            let mut dirs = Vec::new();
            let mut t: f64 = 1.5;
            while t < 88.0 {
                let n = ((360.0 * t.to_radians().sin()) / along).round().max(6.0) as usize;
                for k in 0..n {
                    dirs.push(Angles::new(t, 360.0 * k as f64 / n as f64).dir());
                }
                t += 3.0;
            }
            for i in 0..60 {
                for j in 0..60 {
                    dirs.push(Angles::new(27.0 + 0.1 * i as f64, -3.0 + 0.1 * j as f64).dir());
                }
            }
            let t0 = std::time::Instant::now();
            let pts: Vec<[f64; 2]> = dirs.iter().map(|&d| project(d)).collect();
            let t1 = std::time::Instant::now();
            let u = unique_positions(&pts);
            let t2 = std::time::Instant::now();
            let order = insertion_order(u.pts.len());
            let t3 = std::time::Instant::now();
            let mut verts: Vec<[f64; 2]> = (0..GHOSTS)
                .map(|g| {
                    let a = 2.0 * PI * (g as f64 + 0.5) / GHOSTS as f64;
                    [GHOST_R * a.cos(), GHOST_R * a.sin()]
                })
                .collect();
            verts.extend_from_slice(&u.pts);
            let mut tri = Delaunay::with_ring(&verts, GHOSTS, u.pts.len());
            for &k in &order {
                tri.insert(GHOSTS as u32 + k).unwrap();
            }
            let t4 = std::time::Instant::now();
            let w = solid_angle_weights(&dirs).unwrap();
            let t5 = std::time::Instant::now();
            let ms = |a: std::time::Instant, b: std::time::Instant| (b - a).as_secs_f64() * 1e3;
            let n = dirs.len() as f64;
            println!(
                "{} samples: project {:.1} ms, unique {:.1} ms, order {:.1} ms, triangulate {:.1} ms \
                 ({:.2} steps, {:.2} flips per point); whole {:.1} ms = {:.3} us per sample \
                 (sum {:.6})",
                dirs.len(),
                ms(t0, t1),
                ms(t1, t2),
                ms(t2, t3),
                ms(t3, t4),
                tri.steps as f64 / n,
                tri.flips as f64 / n,
                ms(t4, t5),
                ms(t4, t5) * 1e3 / n,
                w.iter().sum::<f64>()
            );
            // Without the rounds, many more flips: (steps, flips) per point, best of 3.
            let try_order = |order: &[u32]| {
                let mut best = f64::INFINITY;
                let mut stats = (0, 0);
                for _ in 0..3 {
                    let t = std::time::Instant::now();
                    let mut tri = Delaunay::with_ring(&verts, GHOSTS, u.pts.len());
                    for &k in order {
                        tri.insert(GHOSTS as u32 + k).unwrap();
                    }
                    best = best.min(t.elapsed().as_secs_f64() * 1e3);
                    stats = (tri.steps, tri.flips);
                }
                let n = order.len() as f64;
                format!(
                    "{:.2} steps {:.2} flips {best:.1} ms",
                    stats.0 as f64 / n,
                    stats.1 as f64 / n
                )
            };
            let z: Vec<u32> = (0..u.pts.len() as u32).collect();
            println!("  BRIO + Z-order: {}", try_order(&order));
            println!("  Z-order only: {}", try_order(&z));
        }
    }
}
