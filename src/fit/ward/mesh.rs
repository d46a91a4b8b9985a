//! The mesh of measured incident directions, and where a query direction falls in it.
//!
//! All directions here are in the canonical frame (source on the front, z > 0).
//!
//! * **Isotropic** data (one incident azimuth): a chain in theta, rotated in phi at query time
//!   (the rotation lives in [`super::interp`]). A missing normal incidence is synthesised there.
//! * **Anisotropic** data: a planar Delaunay triangulation (`spade`) of the stereographic
//!   projection `(x, y) / (1 + z)`. Stereographic projection maps circles to circles, so the
//!   planar Delaunay triangulation is the spherical one.
//! * **Cocircular points** (every regular theta x phi grid: each grid cell is an isosceles
//!   trapezoid in the projection, so its four corners are cocircular) make the Delaunay
//!   diagonal arbitrary, and spade's choice would then depend on insertion order. The rule
//!   here: before triangulating, every projected point is moved by 1e-9 (far below any
//!   meaningful angle, far above rounding) in a direction hashed from its own quantised
//!   (theta, phi). The perturbed set is in general position, its Delaunay triangulation is
//!   unique, and it depends only on the set of directions, never on their order.
//! * **Collinear projections** (all incident directions on one great circle through the
//!   normal, where the triangulation degenerates): a chain along the line of the points.
//! * **Outside the measured range** (extrapolation rule): the query is moved to the nearest
//!   point of the measured hull (nearest point of the nearest hull edge, or the chain's end),
//!   and the distribution there is used unchanged. The distance moved is reported by
//!   [`Location::outside`] so callers can report the extrapolated region separately.

use crate::bsdf::geom::Dir;
use serde::Serialize;
use spade::{DelaunayTriangulation, Point2, Triangulation};

/// Symmetry of the measured incident directions (`pabopto2bsdf -s`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Symmetry {
    /// One incident azimuth: rotate in phi.
    Isotropic,
    /// Incident phi covers one quadrant: mirror in both axes of that quadrant.
    Quadrilateral,
    /// Incident phi covers a half: mirror across the half's bounding line.
    Bilateral,
    /// Full coverage, no folding.
    Anisotropic,
}

impl Symmetry {
    /// Parses `I`, `Q`, `B`, `A` (case-insensitive); `U` (unknown) means "detect".
    pub fn parse(s: &str) -> Result<Option<Symmetry>, String> {
        match s.trim().to_ascii_uppercase().as_str() {
            "I" => Ok(Some(Symmetry::Isotropic)),
            "Q" => Ok(Some(Symmetry::Quadrilateral)),
            "B" => Ok(Some(Symmetry::Bilateral)),
            "A" => Ok(Some(Symmetry::Anisotropic)),
            "U" | "AUTO" => Ok(None),
            other => Err(format!("unknown symmetry {other:?}: use I, Q, B, U or A")),
        }
    }

    /// Detects symmetry from the phi coverage of the (non-normal) incident directions, as
    /// RADIANCE does: a single azimuth is isotropic; a spread up to 90 degrees one quadrant;
    /// up to 180 degrees one half; otherwise anisotropic. Returns the symmetry and the
    /// smallest phi of the covered arc (radians), the reference for mirroring.
    pub fn detect(incident: &[Dir]) -> (Symmetry, f64) {
        let mut phis: Vec<f64> = incident
            .iter()
            .filter(|d| d.z() < (0.5f64).to_radians().cos())
            .map(|d| d.y().atan2(d.x()).rem_euclid(std::f64::consts::TAU))
            .collect();
        if phis.is_empty() {
            return (Symmetry::Isotropic, 0.0);
        }
        phis.sort_by(|a, b| a.total_cmp(b));
        // The covered arc is the circle minus the largest gap between consecutive azimuths.
        let mut best_gap = phis[0] + std::f64::consts::TAU - phis[phis.len() - 1];
        let mut start = phis[0];
        for w in phis.windows(2) {
            let gap = w[1] - w[0];
            if gap > best_gap {
                best_gap = gap;
                start = w[1];
            }
        }
        let spread = std::f64::consts::TAU - best_gap;
        let tol = 0.5f64.to_radians();
        let sym = if spread < tol {
            Symmetry::Isotropic
        } else if spread <= std::f64::consts::FRAC_PI_2 + tol {
            Symmetry::Quadrilateral
        } else if spread <= std::f64::consts::PI + tol {
            Symmetry::Bilateral
        } else {
            Symmetry::Anisotropic
        };
        (sym, start)
    }
}

/// How the vertices are connected.
#[derive(Clone, Debug)]
pub enum Mesh {
    /// A single vertex: the distribution is used everywhere (rotated when isotropic).
    Single,
    /// Vertices along a scalar parameter (theta for isotropic data, position along the line
    /// for collinear projections); `order` sorts vertices by `param`.
    Chain {
        order: Vec<usize>,
        param: Vec<f64>,
        /// For a line chain, the unit direction of the line in the projection plane.
        line: Option<[f64; 2]>,
    },
    /// Triangles (vertex indices, counter-clockwise) of the stereographic projection.
    Triangles {
        points: Vec<[f64; 2]>,
        tris: Vec<[usize; 3]>,
        /// Hull edges (appear in exactly one triangle).
        hull: Vec<(usize, usize)>,
    },
}

/// Where a query falls: vertex weights (at most three non-zero) and how far it was moved.
#[derive(Clone, Debug, PartialEq)]
pub struct Location {
    /// `(vertex, weight)`, weights summing to one, sorted by vertex index.
    pub weights: Vec<(usize, f64)>,
    /// Distance (projection-plane units or theta radians) the query was moved to reach the
    /// measured range; zero inside.
    pub outside: f64,
}

/// Stereographic projection of a front-hemisphere direction from the south pole.
pub fn stereographic(d: Dir) -> [f64; 2] {
    let k = 1.0 / (1.0 + d.z()).max(1e-12);
    [d.x() * k, d.y() * k]
}

use crate::rng::splitmix64 as splitmix;

/// The deterministic tie-breaking offset of a direction (see the module docs).
fn perturbation(d: Dir) -> [f64; 2] {
    let a = d.angles();
    let phi = if a.theta < 1e-6 { 0.0 } else { a.phi };
    let key = ((a.theta * 1e6).round() as i64 as u64).wrapping_mul(0x1000_0000_01B3)
        ^ ((phi * 1e6).round() as i64 as u64);
    let h = splitmix(key);
    let ang = (h >> 11) as f64 / (1u64 << 53) as f64 * std::f64::consts::TAU;
    [1e-9 * ang.cos(), 1e-9 * ang.sin()]
}

impl Mesh {
    /// A short name for reports.
    pub fn kind(&self) -> &'static str {
        match self {
            Mesh::Single => "single",
            Mesh::Chain { line: None, .. } => "theta-chain",
            Mesh::Chain { line: Some(_), .. } => "line-chain",
            Mesh::Triangles { .. } => "delaunay",
        }
    }

    /// The mesh edges `(a, b)` with `a < b`, each once, sorted.
    pub fn edges(&self) -> Vec<(usize, usize)> {
        let mut e = Vec::new();
        match self {
            Mesh::Single => {}
            Mesh::Chain { order, .. } => {
                for w in order.windows(2) {
                    e.push((w[0].min(w[1]), w[0].max(w[1])));
                }
            }
            Mesh::Triangles { tris, .. } => {
                for t in tris {
                    for k in 0..3 {
                        let (a, b) = (t[k], t[(k + 1) % 3]);
                        e.push((a.min(b), a.max(b)));
                    }
                }
            }
        }
        e.sort();
        e.dedup();
        e
    }

    /// A chain in theta (isotropic data).
    pub fn theta_chain(incident: &[Dir]) -> Mesh {
        if incident.len() < 2 {
            return Mesh::Single;
        }
        let param: Vec<f64> = incident
            .iter()
            .map(|d| d.z().clamp(-1.0, 1.0).acos())
            .collect();
        let mut order: Vec<usize> = (0..incident.len()).collect();
        order.sort_by(|&a, &b| param[a].total_cmp(&param[b]).then(a.cmp(&b)));
        Mesh::Chain {
            order,
            param,
            line: None,
        }
    }

    /// The spherical Delaunay triangulation of front-hemisphere directions, or a line chain
    /// when their projections are collinear.
    pub fn delaunay(incident: &[Dir]) -> Result<Mesh, String> {
        if incident.len() < 2 {
            return Ok(Mesh::Single);
        }
        let points: Vec<[f64; 2]> = incident.iter().map(|&d| stereographic(d)).collect();
        // Collinearity test: the smaller principal extent against the larger.
        let n = points.len() as f64;
        let cx = points.iter().map(|p| p[0]).sum::<f64>() / n;
        let cy = points.iter().map(|p| p[1]).sum::<f64>() / n;
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        for p in &points {
            let (dx, dy) = (p[0] - cx, p[1] - cy);
            sxx += dx * dx;
            sxy += dx * dy;
            syy += dy * dy;
        }
        let tr = sxx + syy;
        let det = sxx * syy - sxy * sxy;
        let disc = ((tr * tr / 4.0) - det).max(0.0).sqrt();
        let (l1, l2) = (tr / 2.0 + disc, (tr / 2.0 - disc).max(0.0));
        if l1 <= 0.0 {
            return Err("all incident directions coincide".into());
        }
        if points.len() == 2 || l2 / l1 < 1e-8 {
            // Principal direction for eigenvalue l1.
            let (ux, uy) = if sxy.abs() > 1e-300 {
                (l1 - syy, sxy)
            } else if sxx >= syy {
                (1.0, 0.0)
            } else {
                (0.0, 1.0)
            };
            let len = (ux * ux + uy * uy).sqrt();
            let u = [ux / len, uy / len];
            let param: Vec<f64> = points.iter().map(|p| p[0] * u[0] + p[1] * u[1]).collect();
            let mut order: Vec<usize> = (0..points.len()).collect();
            order.sort_by(|&a, &b| param[a].total_cmp(&param[b]).then(a.cmp(&b)));
            return Ok(Mesh::Chain {
                order,
                param,
                line: Some(u),
            });
        }
        let mut dt: DelaunayTriangulation<Point2<f64>> = DelaunayTriangulation::new();
        let mut handle_to_vertex = std::collections::HashMap::new();
        for (k, (&p, &d)) in points.iter().zip(incident).enumerate() {
            let e = perturbation(d);
            let h = dt
                .insert(Point2::new(p[0] + e[0], p[1] + e[1]))
                .map_err(|err| format!("triangulation failed at vertex {k}: {err:?}"))?;
            handle_to_vertex.insert(h.index(), k);
        }
        let mut tris = Vec::new();
        for f in dt.inner_faces() {
            let vs = f.vertices();
            let mut t = [0usize; 3];
            for (slot, v) in t.iter_mut().zip(vs.iter()) {
                *slot = *handle_to_vertex
                    .get(&v.fix().index())
                    .ok_or_else(|| "triangulation lost a vertex".to_string())?;
            }
            tris.push(t);
        }
        if tris.is_empty() {
            return Err("triangulation has no triangles".into());
        }
        tris.sort();
        let mut count = std::collections::BTreeMap::new();
        for t in &tris {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                *count.entry((a.min(b), a.max(b))).or_insert(0usize) += 1;
            }
        }
        let hull = count
            .into_iter()
            .filter(|&(_, c)| c == 1)
            .map(|(e, _)| e)
            .collect();
        Ok(Mesh::Triangles { points, tris, hull })
    }

    /// Locates a query. For a theta chain, `q` is the query's theta in radians in `q[0]`; for
    /// a line chain or triangles, its stereographic projection.
    pub fn locate(&self, q: [f64; 2]) -> Location {
        match self {
            Mesh::Single => Location {
                weights: vec![(0, 1.0)],
                outside: 0.0,
            },
            Mesh::Chain { order, param, line } => {
                let s = match line {
                    None => q[0],
                    Some(u) => q[0] * u[0] + q[1] * u[1],
                };
                let first = order[0];
                let last = order[order.len() - 1];
                if s <= param[first] {
                    return Location {
                        weights: vec![(first, 1.0)],
                        outside: param[first] - s,
                    };
                }
                if s >= param[last] {
                    return Location {
                        weights: vec![(last, 1.0)],
                        outside: s - param[last],
                    };
                }
                for w in order.windows(2) {
                    let (a, b) = (w[0], w[1]);
                    if s >= param[a] && s <= param[b] {
                        let span = param[b] - param[a];
                        let t = if span > 0.0 {
                            (s - param[a]) / span
                        } else {
                            0.0
                        };
                        return Location {
                            weights: pair(a, b, t),
                            outside: 0.0,
                        };
                    }
                }
                Location {
                    weights: vec![(last, 1.0)],
                    outside: 0.0,
                }
            }
            Mesh::Triangles { points, tris, hull } => {
                for t in tris {
                    let (a, b, c) = (points[t[0]], points[t[1]], points[t[2]]);
                    if let Some(w) = barycentric(a, b, c, q) {
                        if w.iter().all(|&x| x >= -1e-12) {
                            let mut weights: Vec<(usize, f64)> =
                                t.iter().zip(w).map(|(&v, x)| (v, x.max(0.0))).collect();
                            let s: f64 = weights.iter().map(|x| x.1).sum();
                            weights.iter_mut().for_each(|x| x.1 /= s);
                            weights.sort_by_key(|x| x.0);
                            weights.retain(|x| x.1 > 0.0);
                            return Location {
                                weights,
                                outside: 0.0,
                            };
                        }
                    }
                }
                // Extrapolation: nearest point of the hull.
                let mut best = (f64::INFINITY, 0usize, 0usize, 0.0f64);
                for &(a, b) in hull {
                    let (pa, pb) = (points[a], points[b]);
                    let d = [pb[0] - pa[0], pb[1] - pa[1]];
                    let l2 = d[0] * d[0] + d[1] * d[1];
                    let t = if l2 > 0.0 {
                        (((q[0] - pa[0]) * d[0] + (q[1] - pa[1]) * d[1]) / l2).clamp(0.0, 1.0)
                    } else {
                        0.0
                    };
                    let p = [pa[0] + t * d[0], pa[1] + t * d[1]];
                    let dist = ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2)).sqrt();
                    if dist < best.0 {
                        best = (dist, a, b, t);
                    }
                }
                Location {
                    weights: pair(best.1, best.2, best.3),
                    outside: best.0,
                }
            }
        }
    }
}

/// Weights for a point at fraction `t` from `a` to `b`, sorted by vertex.
fn pair(a: usize, b: usize, t: f64) -> Vec<(usize, f64)> {
    let mut w = vec![(a, 1.0 - t), (b, t)];
    w.sort_by_key(|x| x.0);
    w.retain(|x| x.1 > 0.0);
    w
}

/// Barycentric coordinates of `q` in triangle `(a, b, c)`; `None` if degenerate.
fn barycentric(a: [f64; 2], b: [f64; 2], c: [f64; 2], q: [f64; 2]) -> Option<[f64; 3]> {
    let det = (b[1] - c[1]) * (a[0] - c[0]) + (c[0] - b[0]) * (a[1] - c[1]);
    if det.abs() < 1e-300 {
        return None;
    }
    let l1 = ((b[1] - c[1]) * (q[0] - c[0]) + (c[0] - b[0]) * (q[1] - c[1])) / det;
    let l2 = ((c[1] - a[1]) * (q[0] - c[0]) + (a[0] - c[0]) * (q[1] - c[1])) / det;
    Some([l1, l2, 1.0 - l1 - l2])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::geom::Angles;

    fn grid() -> Vec<Dir> {
        let mut v = Vec::new();
        for &t in &[15.0, 30.0, 45.0, 60.0] {
            for k in 0..8 {
                v.push(Angles::new(t, 45.0 * k as f64).dir());
            }
        }
        v
    }

    fn triangles_as_directions(m: &Mesh, dirs: &[Dir]) -> Vec<[(i64, i64); 3]> {
        let Mesh::Triangles { tris, .. } = m else {
            panic!("not triangles")
        };
        let key = |d: Dir| {
            let a = d.angles();
            ((a.theta * 1e3).round() as i64, (a.phi * 1e3).round() as i64)
        };
        let mut out: Vec<[(i64, i64); 3]> = tris
            .iter()
            .map(|t| {
                let mut k = [key(dirs[t[0]]), key(dirs[t[1]]), key(dirs[t[2]])];
                k.sort();
                k
            })
            .collect();
        out.sort();
        out
    }

    #[test]
    fn regular_grid_is_order_independent() {
        let g = grid();
        let m1 = Mesh::delaunay(&g).unwrap();
        let mut r = g.clone();
        r.reverse();
        r.rotate_left(7);
        let m2 = Mesh::delaunay(&r).unwrap();
        assert_eq!(
            triangles_as_directions(&m1, &g),
            triangles_as_directions(&m2, &r)
        );
        // Euler: a triangulated point set with h hull points has 2n - h - 2 triangles.
        let Mesh::Triangles { tris, hull, .. } = &m1 else {
            unreachable!()
        };
        assert_eq!(tris.len(), 2 * g.len() - hull.len() - 2);
    }

    #[test]
    fn great_circle_through_normal_is_a_line() {
        let v: Vec<Dir> = [-60.0, -30.0, 0.0, 20.0, 50.0]
            .iter()
            .map(|&t: &f64| Angles::new(t.abs(), if t < 0.0 { 210.0 } else { 30.0 }).dir())
            .collect();
        let m = Mesh::delaunay(&v).unwrap();
        assert_eq!(m.kind(), "line-chain");
        assert_eq!(m.edges().len(), 4);
    }

    #[test]
    fn symmetry_detection() {
        let iso: Vec<Dir> = [0.0, 20.0, 40.0]
            .iter()
            .map(|&t| Angles::new(t, 0.0).dir())
            .collect();
        assert_eq!(Symmetry::detect(&iso).0, Symmetry::Isotropic);
        let q: Vec<Dir> = [0.0, 45.0, 90.0]
            .iter()
            .map(|&p| Angles::new(30.0, p).dir())
            .collect();
        assert_eq!(Symmetry::detect(&q).0, Symmetry::Quadrilateral);
        let b: Vec<Dir> = [0.0, 90.0, 180.0]
            .iter()
            .map(|&p| Angles::new(30.0, p).dir())
            .collect();
        assert_eq!(Symmetry::detect(&b).0, Symmetry::Bilateral);
        assert_eq!(Symmetry::detect(&grid()).0, Symmetry::Anisotropic);
    }

    #[test]
    fn locate_inside_and_outside() {
        let g = grid();
        let m = Mesh::delaunay(&g).unwrap();
        let loc = m.locate(stereographic(Angles::new(37.0, 20.0).dir()));
        assert_eq!(loc.outside, 0.0);
        let s: f64 = loc.weights.iter().map(|w| w.1).sum();
        assert!((s - 1.0).abs() < 1e-12);
        let out = m.locate(stereographic(Angles::new(80.0, 20.0).dir()));
        assert!(out.outside > 0.0);
        assert!(out.weights.len() <= 2);
    }
}
