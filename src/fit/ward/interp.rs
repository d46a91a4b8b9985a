//! Displacement interpolation between measured incident directions, and the resulting
//! [`Bsdf`].
//!
//! Along a mesh edge at fraction `t`, each flow `(i -> j, mass f)` of the edge's optimal plan
//! becomes one lobe: direction the slerp of `d_i` and `d_j`, `r^2` the blend of `r_i^2` and
//! `r_j^2`, volume `f` times the linear blend of the two vertices' total volumes (so the total
//! volume interpolates linearly and each lobe's peak follows from its volume). Inside a
//! triangle `(a, b, c)` with barycentric weights, the plans of the two edges leaving the
//! lowest-numbered vertex `a` are combined: flows `a_i -> b_j` (mass `f`) and `a_i -> c_k`
//! (mass `g`) give a lobe of mass `f g / m_i` at the weighted spherical (Karcher) mean of the
//! three directions, which on an edge reduces to the slerp. Vertex numbering is canonical
//! (sorted by theta, phi), so the choice of `a` never depends on file order.
//!
//! Costs are `angle(d_i, d_j)^2 + (r_i - r_j)^2` (REFERENCE §5). RADIANCE's image
//! neighbourhood term is available ([`plan_between_weighted`], `WardOptions::neighbourhood_cost`,
//! `goniod fit ward --neighbourhood-cost`) but off by default: on the frosted-glass and
//! redirecting-film bench files it changed the model's truth error at unmeasured incidences by
//! less than 1% at weight 0.1 and made it worse at 1 (docs/benchmarks.md, "Ward route").

use super::field::LobeField;
use super::lobes::{self, Lobe, LobeSet};
use super::mesh::{stereographic, Location, Mesh, Symmetry};
use super::transport::{self, Plan};
use super::{FitReport, WardError};
use crate::bsdf::geom::{Component, Dir, Hemisphere, Side};
use crate::bsdf::Bsdf;
use crate::fit::clock::Clock;
use glam::DVec3;
use rayon::prelude::*;
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::sync::Arc;
use thread_local::ThreadLocal;

/// One measured component: its vertices (lobe sets, canonical front-source frame), mesh and
/// one optimal plan per mesh edge.
#[derive(Clone, Debug)]
pub struct ComponentModel {
    pub component: Component,
    pub symmetry: Symmetry,
    /// Smallest phi of the measured arc (radians): the reference azimuth for isotropic data
    /// and the mirror line for bilateral/quadrilateral data.
    pub phi_ref: f64,
    pub vertices: Vec<LobeSet>,
    pub mesh: Mesh,
    /// Plans keyed by `(a, b)` with `a < b`, flows from `a` to `b`.
    pub plans: BTreeMap<(usize, usize), Plan>,
    /// BSDF floor (1/sr).
    pub floor: f64,
    /// Whether vertex 0 was synthesised (normal incidence for isotropic data).
    pub synthesised_normal: bool,
}

/// Transport cost between two lobes.
fn cost(a: &Lobe, b: &Lobe) -> f64 {
    let ang = a.dir.angle_to(b.dir);
    let dr = a.r2.sqrt() - b.r2.sqrt();
    ang * ang + dr * dr
}

/// The optimal plan from lobe set `a` to lobe set `b`.
pub fn plan_between(a: &[Lobe], b: &[Lobe]) -> Result<Plan, transport::TransportError> {
    plan_between_weighted(a, b, 0.0)
}

/// Offsets (radians) of the neighbourhood stencil around a lobe's centre.
const STENCIL: [f64; 2] = [0.035, 0.087]; // 2 and 5 degrees

/// The neighbourhood of each lobe in its own set's image: the cube-rooted BSDF of the whole
/// set at the lobe's centre and 2 and 5 degrees from it along the radial (away from the
/// normal) and azimuthal directions, divided by the cube root of the set's largest value so
/// sets of different brightness compare by shape. This is REFERENCE §5's "local
/// neighbourhood of cube-rooted BSDF images" for lobes that are fitted rather than grid cells.
fn neighbourhoods(set: &[Lobe]) -> Vec<[f64; 9]> {
    let eval = |w: DVec3| -> f64 {
        let v = lobes::dsf_to_bsdf(lobes::dsf(set, w), w);
        v.max(0.0).cbrt()
    };
    let raw: Vec<[f64; 9]> = set
        .iter()
        .map(|l| {
            let c = l.dir.vec();
            let t = DVec3::new(c.x, c.y, 0.0);
            let radial = if t.length() > 1e-6 {
                (t - t.dot(c) * c).normalize()
            } else {
                let h = if c.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
                c.cross(h).normalize()
            };
            let perp = c.cross(radial);
            let mut out = [0.0; 9];
            out[0] = eval(c);
            let mut k = 1;
            for &a in &STENCIL {
                for e in [radial, -radial, perp, -perp] {
                    out[k] = eval((c * a.cos() + e * a.sin()).normalize());
                    k += 1;
                }
            }
            out
        })
        .collect();
    let top = raw
        .iter()
        .flat_map(|r| r.iter().copied())
        .fold(0.0, f64::max);
    if top > 0.0 {
        raw.into_iter().map(|r| r.map(|v| v / top)).collect()
    } else {
        raw
    }
}

/// As [`plan_between`], with `weight` times the mean squared difference of the two lobes'
/// [`neighbourhoods`] added to each cost (RADIANCE's image term has weight 0.1).
pub fn plan_between_weighted(
    a: &[Lobe],
    b: &[Lobe],
    weight: f64,
) -> Result<Plan, transport::TransportError> {
    if a.is_empty() || b.is_empty() {
        // A set that is all constant part has no lobes to move: nothing flows, and
        // `along_edge` fades the other side's lobes in place.
        return Ok(Plan {
            n: a.len(),
            m: b.len(),
            flows: Vec::new(),
            cost: 0.0,
        });
    }
    let sa: Vec<f64> = a.iter().map(|l| l.volume()).collect();
    let sb: Vec<f64> = b.iter().map(|l| l.volume()).collect();
    let (na, nb) = if weight > 0.0 {
        (neighbourhoods(a), neighbourhoods(b))
    } else {
        (Vec::new(), Vec::new())
    };
    let mut c = Vec::with_capacity(a.len() * b.len());
    for (i, la) in a.iter().enumerate() {
        for (j, lb) in b.iter().enumerate() {
            let mut k = cost(la, lb);
            if weight > 0.0 {
                let d: f64 = na[i]
                    .iter()
                    .zip(&nb[j])
                    .map(|(x, y)| (x - y) * (x - y))
                    .sum::<f64>()
                    / 9.0;
                k += weight * d;
            }
            c.push(k);
        }
    }
    transport::solve(&sa, &sb, &c)
}

/// The vertices' own lobes, each scaled by its vertex's weight, without displacement: the
/// blend where some vertex has no lobes (nothing to transport to or from).
fn faded(sets: &[(&LobeSet, f64)]) -> Vec<Lobe> {
    sets.iter()
        .filter(|(_, w)| *w > 0.0)
        .flat_map(|(s, w)| {
            s.lobes.iter().map(move |l| Lobe {
                peak: l.peak * w,
                ..*l
            })
        })
        .collect()
}

/// Weighted spherical mean (Karcher mean) of unit vectors; exact slerp for two.
fn spherical_mean(ds: &[DVec3], ws: &[f64]) -> DVec3 {
    let mut m = ds
        .iter()
        .zip(ws)
        .map(|(d, w)| *d * *w)
        .sum::<DVec3>()
        .normalize_or(ds[0]);
    for _ in 0..4 {
        let mut v = DVec3::ZERO;
        for (d, &w) in ds.iter().zip(ws) {
            let c = m.dot(*d).clamp(-1.0, 1.0);
            let perp = *d - c * m;
            let len = perp.length();
            if len > 1e-15 {
                v += w * c.acos() * perp / len;
            }
        }
        let a = v.length();
        if a < 1e-14 {
            break;
        }
        m = (m * a.cos() + v / a * a.sin()).normalize();
    }
    m
}

/// Lobes displaced between two lobe sets at fraction `t`.
fn along_edge(a: &LobeSet, b: &LobeSet, plan: &Plan, t: f64) -> Vec<Lobe> {
    if a.lobes.is_empty() || b.lobes.is_empty() {
        return faded(&[(a, 1.0 - t), (b, t)]);
    }
    let total = (1.0 - t) * a.volume() + t * b.volume();
    plan.flows
        .iter()
        .filter_map(|&(i, j, f)| {
            let (li, lj) = (&a.lobes[i], &b.lobes[j]);
            let d = spherical_mean(&[li.dir.vec(), lj.dir.vec()], &[1.0 - t, t]);
            let r2 = (1.0 - t) * li.r2 + t * lj.r2;
            Some(Lobe::from_volume(Dir::new(d)?, r2, f * total))
        })
        .collect()
}

/// An isotropic component's vertices as one chain in the plane of azimuth `phi_ref`: each
/// rotated there (lobes with it), with normal incidence synthesised when the nearest
/// measured incidence is more than 1 degree off it (that incidence and its mirror image,
/// rotated 180 degrees about the normal, displaced half way). True if it was synthesised.
fn chain_vertices(
    component: Component,
    vertices: &mut Vec<LobeSet>,
    phi_ref: f64,
) -> Result<bool, WardError> {
    for v in vertices.iter_mut() {
        let a = v.incident;
        if a.z() < (0.5f64).to_radians().cos() {
            let phi = a.y().atan2(a.x());
            let rot = phi_ref - phi;
            v.incident = v.incident.rotated_z(rot);
            for l in v.lobes.iter_mut() {
                l.dir = l.dir.rotated_z(rot);
            }
        }
    }
    let min_theta = vertices
        .iter()
        .map(|v| v.incident.z().clamp(-1.0, 1.0).acos())
        .fold(f64::INFINITY, f64::min);
    if min_theta <= 1f64.to_radians() {
        return Ok(false);
    }
    let nearest = vertices
        .iter()
        .min_by(|a, b| b.incident.z().total_cmp(&a.incident.z()))
        .cloned()
        .ok_or_else(|| WardError::Mesh {
            component,
            why: "no vertices".into(),
        })?;
    let mut mirror = nearest.clone();
    for l in mirror.lobes.iter_mut() {
        l.dir = l.dir.rotated_z(std::f64::consts::PI);
    }
    let plan =
        plan_between(&nearest.lobes, &mirror.lobes).map_err(|source| WardError::Transport {
            component,
            a: 0,
            b: 0,
            source,
        })?;
    let lobes = along_edge(&nearest, &mirror, &plan, 0.5);
    let normal = LobeSet {
        incident: Dir::FRONT_NORMAL,
        component,
        lobes,
        peaks: 0,
        error: nearest.error,
        floor: nearest.floor,
        diffuse: nearest.diffuse,
    };
    vertices.insert(0, normal);
    Ok(true)
}

/// The transport plan of every mesh edge, solved in parallel.
fn plan_edges(
    component: Component,
    vertices: &[LobeSet],
    mesh: &Mesh,
    neighbourhood_weight: f64,
) -> Result<BTreeMap<(usize, usize), Plan>, WardError> {
    type Planned = Result<((usize, usize), Plan), WardError>;
    let solved: Vec<Planned> = mesh
        .edges()
        .par_iter()
        .map(|&(a, b)| {
            plan_between_weighted(&vertices[a].lobes, &vertices[b].lobes, neighbourhood_weight)
                .map(|p| ((a, b), p))
                .map_err(|source| WardError::Transport {
                    component,
                    a,
                    b,
                    source,
                })
        })
        .collect();
    let mut plans = BTreeMap::new();
    for s in solved {
        let (k, p) = s?;
        plans.insert(k, p);
    }
    Ok(plans)
}

impl ComponentModel {
    /// Builds mesh and plans for one component's fitted vertices (canonical order, canonical
    /// frame). `forced` overrides the detected symmetry.
    pub fn build(
        component: Component,
        mut vertices: Vec<LobeSet>,
        forced: Option<Symmetry>,
        neighbourhood_weight: f64,
        report: &mut FitReport,
        clock: &dyn Clock,
    ) -> Result<ComponentModel, WardError> {
        let t0 = clock.seconds();
        let mesh_err = |why: String| WardError::Mesh { component, why };
        // Sets without any lobe (nothing measured above zero) carry no mass to move; keep them
        // as zero-volume vertices by giving them one empty-volume lobe would break the plan,
        // so drop them unless every set is empty.
        vertices.retain(|v| v.volume() > 0.0 || v.diffuse > 0.0);
        if vertices.is_empty() {
            return Err(mesh_err(
                "no incident direction has positive measured values".into(),
            ));
        }
        let dirs: Vec<Dir> = vertices.iter().map(|v| v.incident).collect();
        let (detected, phi_ref) = Symmetry::detect(&dirs);
        let symmetry = forced.unwrap_or(detected);
        let floor = vertices
            .iter()
            .map(|v| v.floor)
            .filter(|&f| f > 0.0)
            .fold(f64::INFINITY, f64::min);
        let floor = if floor.is_finite() { floor } else { 0.0 };
        let mut synthesised_normal = false;
        let mesh = if symmetry == Symmetry::Isotropic {
            synthesised_normal = chain_vertices(component, &mut vertices, phi_ref)?;
            let dirs: Vec<Dir> = vertices.iter().map(|v| v.incident).collect();
            Mesh::theta_chain(&dirs)
        } else {
            let dirs: Vec<Dir> = vertices.iter().map(|v| v.incident).collect();
            Mesh::delaunay(&dirs).map_err(mesh_err)?
        };
        report.seconds_mesh += clock.seconds() - t0;
        let t1 = clock.seconds();
        let plans = plan_edges(component, &vertices, &mesh, neighbourhood_weight)?;
        report.seconds_transport += clock.seconds() - t1;
        Ok(ComponentModel {
            component,
            symmetry,
            phi_ref,
            vertices,
            mesh,
            plans,
            floor,
            synthesised_normal,
        })
    }

    /// Number of planned edges.
    pub fn edge_count(&self) -> usize {
        self.plans.len()
    }

    /// The symmetry transform (a rotation or mirror about Z) that maps a canonical-frame
    /// incident direction into the measured range, and the location found there.
    /// Returns `(location, transform)`, where the transform maps query frame to data frame
    /// and is its own inverse for mirrors (rotations are returned as angles).
    fn locate(&self, incident: Dir) -> (Location, Frame) {
        match self.symmetry {
            Symmetry::Isotropic => {
                let theta = incident.z().clamp(-1.0, 1.0).acos();
                let rot = if incident.z() < 1.0 - 1e-12 {
                    self.phi_ref - incident.y().atan2(incident.x())
                } else {
                    0.0
                };
                let loc = self.mesh.locate([theta, 0.0]);
                (loc, Frame::Rotate(rot))
            }
            Symmetry::Anisotropic => (self.mesh.locate(stereographic(incident)), Frame::Identity),
            Symmetry::Bilateral | Symmetry::Quadrilateral => {
                let axes: Vec<f64> = if self.symmetry == Symmetry::Bilateral {
                    vec![self.phi_ref]
                } else {
                    vec![self.phi_ref, self.phi_ref + std::f64::consts::FRAC_PI_2]
                };
                let mut cands = vec![Frame::Identity];
                for &a in &axes {
                    cands.push(Frame::Mirror(a));
                }
                if axes.len() == 2 {
                    cands.push(Frame::Rotate(std::f64::consts::PI));
                }
                let mut best: Option<(Location, Frame)> = None;
                for f in cands {
                    let q = f.apply(incident);
                    let loc = self.mesh.locate(stereographic(q));
                    let better = match &best {
                        None => true,
                        Some((b, _)) => loc.outside < b.outside - 1e-12,
                    };
                    if better {
                        best = Some((loc, f));
                    }
                }
                best.unwrap_or((self.mesh.locate(stereographic(incident)), Frame::Identity))
            }
        }
    }

    /// Interpolated lobes (canonical frame, data-frame transform undone) and the constant
    /// BSDF part for a canonical-frame incident direction.
    pub fn lobes_at(&self, incident: Dir) -> (Vec<Lobe>, f64) {
        let (loc, frame) = self.locate(incident);
        let (mut lobes, diffuse) = self.lobes_at_location(&loc);
        let inv = frame.inverse();
        for l in lobes.iter_mut() {
            l.dir = inv.apply(l.dir);
        }
        (lobes, diffuse)
    }

    /// The vertices a location blends, with their weights, once an edge or triangle without
    /// planned transports has fallen back to one vertex (the nearest, or the first).
    fn blended(&self, loc: &Location) -> Vec<(usize, f64)> {
        let w = &loc.weights;
        match w.len() {
            2 if !self.plans.contains_key(&(w[0].0, w[1].0)) => {
                vec![(if w[0].1 >= w[1].1 { w[0].0 } else { w[1].0 }, 1.0)]
            }
            3 if !(self.plans.contains_key(&(w[0].0, w[1].0))
                && self.plans.contains_key(&(w[0].0, w[2].0))) =>
            {
                vec![(w[0].0, 1.0)]
            }
            _ => w.clone(),
        }
    }

    /// Interpolated lobes at mesh location `loc` (data frame), and the constant part: the
    /// vertices' own, blended with the weights the lobes' totals blend with.
    pub fn lobes_at_location(&self, loc: &Location) -> (Vec<Lobe>, f64) {
        let w = self.blended(loc);
        let diffuse = w.iter().map(|&(k, x)| x * self.vertices[k].diffuse).sum();
        let lobes = match w.len() {
            0 => Vec::new(),
            1 => self.vertices[w[0].0].lobes.clone(),
            2 => {
                let (a, b) = (w[0].0, w[1].0);
                match self.plans.get(&(a, b)) {
                    Some(p) => along_edge(&self.vertices[a], &self.vertices[b], p, w[1].1),
                    None => self.vertices[a].lobes.clone(),
                }
            }
            _ => self.in_triangle(w[0], w[1], w[2]),
        };
        (lobes, diffuse)
    }

    fn in_triangle(&self, a: (usize, f64), b: (usize, f64), c: (usize, f64)) -> Vec<Lobe> {
        let (Some(pab), Some(pac)) = (self.plans.get(&(a.0, b.0)), self.plans.get(&(a.0, c.0)))
        else {
            return self.vertices[a.0].lobes.clone();
        };
        let (va, vb, vc) = (
            &self.vertices[a.0],
            &self.vertices[b.0],
            &self.vertices[c.0],
        );
        if va.lobes.is_empty() || vb.lobes.is_empty() || vc.lobes.is_empty() {
            return faded(&[(va, a.1), (vb, b.1), (vc, c.1)]);
        }
        let total = a.1 * va.volume() + b.1 * vb.volume() + c.1 * vc.volume();
        // Flows of each plan grouped by source lobe (plans are row-major, so contiguous).
        let mut by_source_ac: Vec<Vec<(usize, f64)>> = vec![Vec::new(); va.lobes.len()];
        let mut mass = vec![0.0; va.lobes.len()];
        for &(i, k, g) in &pac.flows {
            by_source_ac[i].push((k, g));
            mass[i] += g;
        }
        let ws = [a.1, b.1, c.1];
        let mut out = Vec::new();
        for &(i, j, f) in &pab.flows {
            if mass[i] <= 0.0 {
                continue;
            }
            let (li, lj) = (&va.lobes[i], &vb.lobes[j]);
            for &(k, g) in &by_source_ac[i] {
                let lk = &vc.lobes[k];
                let m = f * g / mass[i];
                let d = spherical_mean(&[li.dir.vec(), lj.dir.vec(), lk.dir.vec()], &ws);
                let r2 = ws[0] * li.r2 + ws[1] * lj.r2 + ws[2] * lk.r2;
                if let Some(d) = Dir::new(d) {
                    out.push(Lobe::from_volume(d, r2, m * total));
                }
            }
        }
        out
    }
}

/// A rotation or mirror about the Z axis, mapping query frame to data frame.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Frame {
    Identity,
    /// Rotation about Z by this angle (radians).
    Rotate(f64),
    /// Mirror across the vertical plane containing azimuth `a` (radians).
    Mirror(f64),
}

impl Frame {
    fn apply(self, d: Dir) -> Dir {
        match self {
            Frame::Identity => d,
            Frame::Rotate(a) => d.rotated_z(a),
            Frame::Mirror(a) => {
                let (s, c) = (2.0 * a).sin_cos();
                let v = d.vec();
                Dir::from_unit(DVec3::new(c * v.x + s * v.y, s * v.x - c * v.y, v.z))
            }
        }
    }
    fn inverse(self) -> Frame {
        match self {
            Frame::Rotate(a) => Frame::Rotate(-a),
            f => f,
        }
    }
}

/// The data-driven BSDF: every measured component, interpolated at any incident direction.
#[derive(Debug)]
pub struct WardModel {
    pub components: Vec<ComponentModel>,
    /// The last few interpolated lobe sets, per thread: evaluating many outgoing directions
    /// for one incident direction (tensor-tree rows, hemispherical integrals) then
    /// interpolates once. Per thread, so parallel builders working on different incident
    /// directions neither share a lock nor evict each other's entries.
    cache: ThreadLocal<RefCell<Vec<CacheEntry>>>,
}

/// A cached field: component, the incident direction's bits, the field.
type CacheEntry = (Component, [u64; 3], Arc<LobeField>);

/// Fields kept per thread by [`WardModel::lobes_at`].
const CACHE_LEN: usize = 8;

impl WardModel {
    pub fn new(components: Vec<ComponentModel>) -> WardModel {
        WardModel {
            components,
            cache: ThreadLocal::new(),
        }
    }

    /// The component model for `c`, if measured.
    pub fn component(&self, c: Component) -> Option<&ComponentModel> {
        self.components.iter().find(|m| m.component == c)
    }

    /// Interpolated lobes (true frame, DSF) for `incident` in component `c`; empty if `c` was
    /// not measured.
    pub fn lobes_at(&self, c: Component, incident: Dir) -> Arc<LobeField> {
        let key = [
            incident.x().to_bits(),
            incident.y().to_bits(),
            incident.z().to_bits(),
        ];
        let cache = self.cache.get_or_default();
        if let Some(hit) = cache
            .borrow()
            .iter()
            .find(|e| e.0 == c && e.1 == key)
            .map(|e| e.2.clone())
        {
            return hit;
        }
        let (lobes, diffuse) = match self.component(c) {
            None => (Vec::new(), 0.0),
            Some(m) => {
                let canon = super::uncanonical_dir(incident, c.source);
                let (mut l, diffuse) = m.lobes_at(canon);
                if c.source == Side::Back {
                    for x in l.iter_mut() {
                        x.dir = x.dir.flipped_z();
                    }
                }
                (l, diffuse)
            }
        };
        let lobes = Arc::new(LobeField::with_diffuse(lobes, diffuse));
        let mut cache = cache.borrow_mut();
        if cache.len() >= CACHE_LEN {
            cache.remove(0);
        }
        cache.push((c, key, lobes.clone()));
        lobes
    }

    /// Floor of component `c` (0 if not measured).
    pub fn floor(&self, c: Component) -> f64 {
        self.component(c).map(|m| m.floor).unwrap_or(0.0)
    }

    /// The narrowest lobe of any vertex (FWHM, radians), for choosing an output resolution.
    pub fn narrowest_fwhm(&self) -> Option<f64> {
        self.components
            .iter()
            .flat_map(|m| m.vertices.iter())
            .flat_map(|v| v.lobes.iter())
            .filter(|l| l.volume() > 1e-4)
            .map(|l| l.fwhm())
            .min_by(|a, b| a.total_cmp(b))
    }
}

impl Bsdf for WardModel {
    fn eval(&self, incident: Dir, outgoing: Dir) -> f64 {
        let c = Component::of(incident, outgoing);
        let Some(m) = self.component(c) else {
            return 0.0;
        };
        self.lobes_at(c, incident).bsdf(outgoing, m.floor)
    }

    fn components(&self) -> Vec<Component> {
        self.components.iter().map(|m| m.component).collect()
    }

    fn describe(&self) -> String {
        let parts: Vec<String> = self
            .components
            .iter()
            .map(|m| {
                format!(
                    "{} {} x{} ({:?})",
                    m.component,
                    m.mesh.kind(),
                    m.vertices.len(),
                    m.symmetry
                )
            })
            .collect();
        format!("Ward data-driven interpolant: {}", parts.join(", "))
    }

    fn hemispherical(&self, incident: Dir, kind: Hemisphere) -> f64 {
        crate::bsdf::shirley_chiu::integrate_hemisphere(incident, kind, 128, |o| {
            self.eval(incident, o)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::geom::Angles;

    #[test]
    fn neighbourhood_term_pairs_lobes_by_image() {
        // A narrow bright lobe and a broad faint one of equal volume swap places between the
        // two sets. By angle and radius alone each lobe stays where it is (the direction
        // change costs more than the radius change); with the image term each lobe moves to
        // the one whose surroundings look alike.
        let (d1, d2) = (Angles::new(30.0, 0.0).dir(), Angles::new(36.0, 0.0).dir());
        let narrow = |d| Lobe::from_volume(d, 1f64.to_radians().powi(2), 1.0);
        let broad = |d| Lobe::from_volume(d, 4f64.to_radians().powi(2), 1.0);
        let a = [narrow(d1), broad(d2)];
        let b = [broad(d1), narrow(d2)];
        let plain = plan_between(&a, &b).unwrap();
        assert_eq!(plain, plan_between_weighted(&a, &b, 0.0).unwrap());
        let by_place: Vec<(usize, usize)> = plain.flows.iter().map(|f| (f.0, f.1)).collect();
        assert_eq!(by_place, vec![(0, 0), (1, 1)]);
        let imaged = plan_between_weighted(&a, &b, 1.0).unwrap();
        let by_image: Vec<(usize, usize)> = imaged.flows.iter().map(|f| (f.0, f.1)).collect();
        assert_eq!(by_image, vec![(0, 1), (1, 0)]);
        let mass: f64 = imaged.flows.iter().map(|f| f.2).sum();
        assert!((mass - 1.0).abs() < 1e-12);
    }
}
