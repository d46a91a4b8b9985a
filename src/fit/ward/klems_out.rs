//! Klems matrices of a fitted model, with stratified sampling inside each patch pair (the
//! foundation's `KlemsMatrix::from_fn` samples centres only, which misses any peak narrower
//! than a patch).

use super::interp::WardModel;
use super::output::OutputError;
use crate::bsdf::geom::{Component, Dir};
use crate::bsdf::klems::{KlemsBasis, KlemsMatrix};
use crate::bsdf::Bsdf;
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

/// A Klems Full matrix for component `c`: each value is the projected-solid-angle average of
/// the model over `k_out x k_out` points of the outgoing patch, averaged again over `k_in x
/// k_in` incident directions inside the incident patch (what `bsdf2klems` estimates by Monte
/// Carlo, here stratified and deterministic). Incident rows run in parallel.
pub fn klems_matrix(
    model: &WardModel,
    c: Component,
    k_in: usize,
    k_out: usize,
) -> Result<KlemsMatrix, OutputError> {
    let basis = KlemsBasis::full();
    let bounds = patch_bounds(&basis);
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
    KlemsMatrix::new(basis.clone(), basis, values)
        .ok_or_else(|| OutputError::Xml("Klems matrix size mismatch".into()))
}

/// The Klems Full XML document with every measured component.
pub fn klems_xml(
    model: &WardModel,
    k_in: usize,
    k_out: usize,
    meta: &Metadata,
) -> Result<XmlBsdf, OutputError> {
    let comps = model.components();
    if comps.is_empty() {
        return Err(OutputError::Empty);
    }
    let mats = comps
        .into_iter()
        .map(|c| klems_matrix(model, c, k_in, k_out).map(|m| (c, m)))
        .collect::<Result<Vec<_>, _>>()?;
    XmlBsdf::new_klems(meta, mats).map_err(|e| OutputError::Xml(e.to_string()))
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
}
