//! Writing a [`WardModel`] as RADIANCE tensor trees and Klems matrices.
//!
//! The model is a [`Bsdf`], so a tree is "sample the model with the foundation's builder"
//! (`TensorTree::from_fn_rank3/4`, which evaluates in bounded boxes, never a dense 2^7 rank-4
//! array). What this module adds is the choice of rank and resolution, and the Klems matrix
//! with stratified sampling inside each patch pair (the foundation's `KlemsMatrix::from_fn`
//! samples centres only).

use super::interp::WardModel;
use super::mesh::Symmetry;
use crate::bsdf::geom::{Component, Dir};
use crate::bsdf::klems::{KlemsBasis, KlemsMatrix};
use crate::bsdf::ttree::{Prune, TensorTree, TreeOptions};
use crate::bsdf::Bsdf;
use crate::formats::xml::{Metadata, XmlBsdf};
use glam::DVec3;
use rayon::prelude::*;
use thiserror::Error;

/// Why no output could be written.
#[derive(Debug, Error)]
pub enum OutputError {
    #[error("the model has no measured component")]
    Empty,
    #[error("building the {component} tree: {message}")]
    Tree {
        component: Component,
        message: String,
    },
    #[error("assembling the XML: {0}")]
    Xml(String),
}

/// Rank 3 when every component is isotropic (the rank-3 tree is exactly what the isotropic
/// chain can represent), else rank 4.
pub fn auto_rank(model: &WardModel) -> u32 {
    if model
        .components
        .iter()
        .all(|c| c.symmetry == Symmetry::Isotropic)
    {
        3
    } else {
        4
    }
}

/// The smallest `log2_res` whose outgoing cells resolve the narrowest fitted lobe: cell width
/// (`sqrt(pi / 4^N)` radians of projected solid angle, i.e. about `sqrt(2 pi) / 2^N` at the
/// normal) at most half the lobe's FWHM. Capped at 7 for rank 4 and 9 for rank 3 (memory
/// and RADIANCE's own limits), at least 4. Returns the resolution and a sentence saying why.
pub fn auto_resolution(model: &WardModel, rank: u32) -> (u32, String) {
    let cap = if rank == 4 { 7 } else { 9 };
    let Some(fwhm) = model.narrowest_fwhm() else {
        return (6, "no lobes; default resolution 6".into());
    };
    let mut n = 4;
    while n < cap && (2.0 * std::f64::consts::PI).sqrt() / f64::from(1u32 << n) > 0.5 * fwhm {
        n += 1;
    }
    let cell_deg = ((2.0 * std::f64::consts::PI).sqrt() / f64::from(1u32 << n)).to_degrees();
    (
        n,
        format!(
            "resolution {n}: cells ~{cell_deg:.2} deg against the narrowest lobe's FWHM {:.2} deg{}",
            fwhm.to_degrees(),
            if cell_deg > 0.5 * fwhm.to_degrees() {
                format!(" (capped at {cap} for rank {rank})")
            } else {
                String::new()
            }
        ),
    )
}

/// One tree per measured component.
pub fn tensor_trees(
    model: &WardModel,
    rank: u32,
    log2_res: u32,
    prune: Prune,
) -> Result<Vec<(Component, TensorTree)>, OutputError> {
    let opts = TreeOptions {
        log2_res,
        supersample: true,
        prune,
    };
    let comps = model.components();
    if comps.is_empty() {
        return Err(OutputError::Empty);
    }
    let mut out = Vec::new();
    for c in comps {
        let f = |i: Dir, o: Dir| model.eval(i, o);
        let t = if rank == 3 {
            TensorTree::from_fn_rank3(c, &opts, f)
        } else {
            TensorTree::from_fn_rank4(c, &opts, f)
        }
        .map_err(|e| OutputError::Tree {
            component: c,
            message: e.to_string(),
        })?;
        out.push((c, t));
    }
    Ok(out)
}

/// The tensor-tree XML document.
pub fn tensor_tree_xml(
    model: &WardModel,
    rank: u32,
    log2_res: u32,
    prune: Prune,
    meta: &Metadata,
) -> Result<XmlBsdf, OutputError> {
    let trees = tensor_trees(model, rank, log2_res, prune)?;
    XmlBsdf::new_ttree(meta, trees).map_err(|e| OutputError::Xml(e.to_string()))
}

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
