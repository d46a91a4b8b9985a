//! Klems matrices of a fitted model, with stratified sampling inside each patch pair (the
//! foundation's `KlemsMatrix::from_fn` samples centres only, which misses any peak narrower
//! than a patch).

use super::interp::WardModel;
use crate::bsdf::geom::{Component, Dir};
use crate::bsdf::klems::{KlemsBasis, KlemsMatrix};
use crate::bsdf::Bsdf;
use crate::fit::export::ExportError;
use crate::formats::xml::{Metadata, XmlBsdf};
use glam::DVec3;
use rayon::prelude::*;

/// Patch bounds of a Klems basis: `(theta_min, theta_max, phi_min, phi_max)` in degrees, in
/// the basis's own (outgoing, +Z) frame.
fn patch_bounds(basis: &KlemsBasis) -> Vec<(f64, f64, f64, f64)> {
    let mut out = Vec::with_capacity(basis.len());
    for r in basis.rings() {
        for j in 0..r.n_phi {
            let w = 360.0 / r.n_phi as f64;
            let c = w * j as f64;
            out.push((r.theta_min, r.theta_max, c - 0.5 * w, c + 0.5 * w));
        }
    }
    out
}

/// `k x k` stratified points of a patch, each standing for an equal projected solid angle
/// (uniform in `sin^2 theta` and in phi), as unit vectors of the basis's +Z frame.
fn patch_points(b: (f64, f64, f64, f64), k: usize) -> Vec<DVec3> {
    let (t0, t1, p0, p1) = b;
    let (s0, s1) = (t0.to_radians().sin().powi(2), t1.to_radians().sin().powi(2));
    let mut v = Vec::with_capacity(k * k);
    for a in 0..k {
        let s2 = s0 + (s1 - s0) * (a as f64 + 0.5) / k as f64;
        let st = s2.sqrt();
        let ct = (1.0 - s2).max(0.0).sqrt();
        for c in 0..k {
            let p = (p0 + (p1 - p0) * (c as f64 + 0.5) / k as f64).to_radians();
            v.push(DVec3::new(st * p.cos(), st * p.sin(), ct));
        }
    }
    v
}

/// A Klems matrix of any BSDF for component `c` on `basis` (incident and outgoing alike):
/// each value is the projected-solid-angle average of the model over `k_out x k_out` points
/// of the outgoing patch, averaged again over `k_in x k_in` incident directions inside the
/// incident patch (what `bsdf2klems` estimates by Monte Carlo, here stratified and
/// deterministic). Incident columns run in parallel.
pub fn klems_matrix<B: Bsdf + ?Sized>(
    model: &B,
    c: Component,
    basis: &KlemsBasis,
    k_in: usize,
    k_out: usize,
) -> Result<KlemsMatrix, ExportError> {
    let (k_in, k_out) = (k_in.max(1), k_out.max(1));
    let bounds = patch_bounds(basis);
    let n = basis.len();
    let det = c.detector().sign();
    // Outgoing points on the detector side.
    let out_pts: Vec<Vec<Dir>> = bounds
        .iter()
        .map(|&b| {
            patch_points(b, k_out)
                .into_iter()
                .map(|v| Dir::from_unit(DVec3::new(v.x, v.y, det * v.z)))
                .collect()
        })
        .collect();
    // Incident patches: the reverse of an outgoing patch on the side opposite the source
    // (as `KlemsBasis::incident_centre`).
    let src_other = c.source.other().sign();
    let columns: Vec<Vec<f64>> = (0..n)
        .into_par_iter()
        .map(|i| {
            let incs: Vec<Dir> = patch_points(bounds[i], k_in)
                .into_iter()
                .map(|v| Dir::from_unit(DVec3::new(-v.x, -v.y, -src_other * v.z)))
                .collect();
            let mut col = vec![0.0; n];
            for &inc in &incs {
                for (o, pts) in out_pts.iter().enumerate() {
                    let s: f64 = pts.iter().map(|&od| model.eval(inc, od)).sum();
                    col[o] += s / pts.len() as f64;
                }
            }
            col.iter_mut().for_each(|x| *x /= incs.len() as f64);
            col
        })
        .collect();
    let mut values = vec![0.0; n * n];
    for (i, col) in columns.iter().enumerate() {
        for (o, &v) in col.iter().enumerate() {
            values[o * n + i] = v;
        }
    }
    KlemsMatrix::new(basis.clone(), basis.clone(), values)
        .ok_or_else(|| ExportError::Xml("Klems matrix size mismatch".into()))
}

/// The Klems Full XML document of a Ward model with every measured component.
pub fn klems_xml(
    model: &WardModel,
    k_in: usize,
    k_out: usize,
    meta: &Metadata,
) -> Result<XmlBsdf, ExportError> {
    klems_xml_on(model, &KlemsBasis::full(), k_in, k_out, meta)
}

/// The Klems XML document of any BSDF on `basis`, one block per component it has.
pub fn klems_xml_on<B: Bsdf + ?Sized>(
    model: &B,
    basis: &KlemsBasis,
    k_in: usize,
    k_out: usize,
    meta: &Metadata,
) -> Result<XmlBsdf, ExportError> {
    let comps = model.components();
    if comps.is_empty() {
        return Err(ExportError::Empty);
    }
    let mats = comps
        .into_iter()
        .map(|c| klems_matrix(model, c, basis, k_in, k_out).map(|m| (c, m)))
        .collect::<Result<Vec<_>, _>>()?;
    XmlBsdf::new_klems(meta, mats).map_err(|e| ExportError::Xml(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patch_points_lie_in_their_patch() {
        let basis = KlemsBasis::full();
        let bounds = patch_bounds(&basis);
        assert_eq!(bounds.len(), 145);
        for (k, &b) in bounds.iter().enumerate() {
            for p in patch_points(b, 3) {
                let d = Dir::from_unit(p);
                assert_eq!(basis.outgoing_patch(d), k, "patch {k}");
                // The incident construction lands in the same incident patch.
                let inc = Dir::from_unit(DVec3::new(-p.x, -p.y, -p.z));
                assert_eq!(basis.incident_patch(inc.flipped_z()), k);
            }
        }
    }

    /// `a + b |i.z| + c |o.z|^2` on one component (zero elsewhere): its exact patch averages
    /// under projected solid angle are known in closed form, so they check the weighting
    /// (uniform in sin² theta, i.e. cos-weighted) and which incident patch each column is.
    struct Smooth {
        c: Component,
    }
    impl Bsdf for Smooth {
        fn eval(&self, i: Dir, o: Dir) -> f64 {
            if Component::of(i, o) != self.c {
                return 0.0;
            }
            0.2 + 0.5 * i.z().abs() + 0.3 * o.z() * o.z()
        }
        fn components(&self) -> Vec<Component> {
            vec![self.c]
        }
        fn describe(&self) -> String {
            "smooth".into()
        }
    }

    /// Projected-solid-angle averages of |cos theta| and cos² theta over a ring.
    fn ring_means(t0: f64, t1: f64) -> (f64, f64) {
        let (s0, s1) = (t0.to_radians().sin().powi(2), t1.to_radians().sin().powi(2));
        let cos = 2.0 / 3.0 * ((1.0 - s0).powf(1.5) - (1.0 - s1).powf(1.5)) / (s1 - s0);
        let cos2 = 1.0 - 0.5 * (s0 + s1);
        (cos, cos2)
    }

    #[test]
    fn values_are_projected_solid_angle_averages_on_every_basis_and_side() {
        use crate::bsdf::geom::Hemisphere;
        for basis in [
            KlemsBasis::full(),
            KlemsBasis::half(),
            KlemsBasis::quarter(),
        ] {
            let ring_of: Vec<(f64, f64)> = basis
                .rings()
                .iter()
                .flat_map(|r| std::iter::repeat_n((r.theta_min, r.theta_max), r.n_phi))
                .collect();
            for c in Component::ALL {
                let m = klems_matrix(&Smooth { c }, c, &basis, 8, 2).unwrap();
                assert_eq!(m.n_incident(), basis.len());
                for (o, &(to0, to1)) in ring_of.iter().enumerate() {
                    for (i, &(ti0, ti1)) in ring_of.iter().enumerate() {
                        let want =
                            0.2 + 0.5 * ring_means(ti0, ti1).0 + 0.3 * ring_means(to0, to1).1;
                        let got = m.get(o, i);
                        // Midpoint rule in sin² theta: the cos² term is exact, |cos| is
                        // within ~1e-3 near the horizon at 8 strata (solid-angle or
                        // uniform-theta weighting would be ~6 % off there).
                        assert!(
                            (got / want - 1.0).abs() < 2e-3,
                            "{} {c} o{o} i{i}: {got} vs {want}",
                            basis.name()
                        );
                    }
                }
                // The matrix evaluates like the model at patch centres of its own component,
                // and nothing is written for another one.
                let (i, o) = (
                    basis.incident_centre(3, c.source),
                    basis.outgoing_centre(5, c.detector()),
                );
                assert_eq!(Component::of(i, o), c);
                assert!(m.eval(i, o) > 0.2);
                assert_eq!(Hemisphere::of(i, o), c.kind);
            }
        }
    }

    #[test]
    fn a_lambertian_is_constant_and_conserves_its_albedo() {
        struct Lambert;
        impl Bsdf for Lambert {
            fn eval(&self, i: Dir, o: Dir) -> f64 {
                if i.z() * o.z() > 0.0 {
                    0.6 / std::f64::consts::PI
                } else {
                    0.0
                }
            }
            fn components(&self) -> Vec<Component> {
                Component::ALL
                    .into_iter()
                    .filter(|c| c.kind == crate::bsdf::geom::Hemisphere::Reflection)
                    .collect()
            }
            fn describe(&self) -> String {
                "lambert".into()
            }
        }
        let doc = klems_xml_on(&Lambert, &KlemsBasis::half(), 2, 3, &Metadata::default()).unwrap();
        assert_eq!(doc.blocks().len(), 2);
        for b in doc.blocks() {
            let crate::formats::xml::BlockData::Klems(m) = &b.data else {
                panic!("not Klems")
            };
            assert_eq!(m.n_incident(), 77);
            for &v in m.values() {
                assert!((v - 0.6 / std::f64::consts::PI).abs() < 1e-12);
            }
            let i = m.incident_basis.incident_centre(10, b.component.source);
            assert!((m.hemispherical(i) - 0.6).abs() < 1e-9);
        }
    }

    #[test]
    fn no_components_is_an_error() {
        struct Nothing;
        impl Bsdf for Nothing {
            fn eval(&self, _: Dir, _: Dir) -> f64 {
                0.0
            }
            fn components(&self) -> Vec<Component> {
                Vec::new()
            }
            fn describe(&self) -> String {
                "nothing".into()
            }
        }
        let e = klems_xml_on(&Nothing, &KlemsBasis::full(), 1, 1, &Metadata::default());
        assert!(matches!(e, Err(ExportError::Empty)));
    }
}
