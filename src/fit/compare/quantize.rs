//! A candidate's structure applied to any model, for held-out errors.
//!
//! Held-out errors need each candidate rebuilt from a model fitted without the held-out data.
//! Rebuilding every tree for every held-out fit would multiply the most expensive step (a
//! rank-4 tree at `-g 6` takes minutes) by six. A tree (or Klems matrix) answers every pair in
//! a cell with one value sampled at the cell's centre, so the candidate built from a model `M`
//! answers `(i, o)` with `M(centre_i, centre_o)`. [`Quantized`] does exactly that, without
//! building anything: it is the candidate without its pruning and super-sampling (both move
//! values by a few percent inside smooth regions; the truth error, when known, measures the
//! real file).

use crate::bsdf::klems::KlemsBasis;
use crate::bsdf::shirley_chiu::{disk_to_square, square_to_dir_on, square_to_disk};
use crate::bsdf::{Bsdf, Component, Dir};
use glam::DVec3;

/// The cell structure of a candidate.
#[derive(Clone, Debug)]
pub enum Cells {
    /// The model itself (the Walter parameters).
    Exact,
    /// A rank-3 tensor tree at `2^log2` cells per dimension.
    Tree3(u32),
    /// A rank-4 tensor tree at `2^log2` cells per dimension.
    Tree4(u32),
    /// A Klems matrix on a basis.
    Klems(KlemsBasis),
}

/// `model` seen through `cells`.
pub struct Quantized<'a> {
    pub model: &'a dyn Bsdf,
    pub cells: Cells,
}

fn snap(p: f64, n: f64) -> f64 {
    ((p.clamp(0.0, 1.0 - 1e-12) * n).floor() + 0.5) / n
}

impl Bsdf for Quantized<'_> {
    fn eval(&self, i: Dir, o: Dir) -> f64 {
        match &self.cells {
            Cells::Exact => self.model.eval(i, o),
            Cells::Tree3(g) => {
                // As TensorTree::position for rank 3: dimension 0 is 0.5 - 0.5 sin(theta_i);
                // dimensions 1-2 the outgoing vector rotated so the reversed incident vector
                // points along +X, i.e. the incident vector lies in the phi = 180 plane.
                let n = f64::from(1u32 << g);
                let (ix, iy) = (i.x(), i.y());
                let rot = -(-iy).atan2(-ix);
                let ro = o.rotated_z(rot);
                let p0 = snap((0.5 - 0.5 * (ix * ix + iy * iy).sqrt()).min(0.5 - 1e-12), n);
                let s = (1.0 - 2.0 * p0).clamp(0.0, 1.0);
                let zi = i.side().sign() * (1.0 - s * s).max(0.0).sqrt();
                let ci = Dir::from_unit(DVec3::new(-s, 0.0, zi));
                let (a, b) = disk_to_square(ro.x(), ro.y());
                let co = square_to_dir_on(snap(a, n), snap(b, n), o.side().sign());
                self.model.eval(ci, co)
            }
            Cells::Tree4(g) => {
                let n = f64::from(1u32 << g);
                let (a, b) = disk_to_square(-i.x(), -i.y());
                let (x, y) = square_to_disk(snap(a, n), snap(b, n));
                let z = i.side().sign() * (1.0 - x * x - y * y).max(0.0).sqrt();
                let ci = Dir::from_xyz(-x, -y, z).unwrap_or(i);
                let (c, d) = disk_to_square(o.x(), o.y());
                let co = square_to_dir_on(snap(c, n), snap(d, n), o.side().sign());
                self.model.eval(ci, co)
            }
            Cells::Klems(basis) => {
                let comp = Component::of(i, o);
                let ki = basis.incident_patch(i);
                let ko = basis.outgoing_patch(o);
                let ci = basis.incident_centre(ki, comp.source);
                let co = basis.outgoing_centre(ko, comp.detector());
                self.model.eval(ci, co)
            }
        }
    }
    fn components(&self) -> Vec<Component> {
        self.model.components()
    }
    fn describe(&self) -> String {
        format!("{:?} cells of {}", self.cells, self.model.describe())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::ttree::{Prune, TensorTree, TreeOptions};
    use crate::bsdf::walter::{WalterModel, WalterParams};
    use crate::bsdf::{Angles, Hemisphere, Side};

    fn walter() -> WalterModel {
        WalterModel::both_sides(WalterParams {
            kd: 0.1,
            ksr: 0.3,
            f0r: 0.04,
            alpha_r: 0.3,
            kst: 0.6,
            eta_i: 1.0,
            eta_o: 1.5,
            f0t: 0.04,
            alpha_t: 0.4,
        })
    }

    #[test]
    fn quantized_model_matches_an_unpruned_tree() {
        let m = walter();
        let c = Component::new(Side::Front, Hemisphere::Transmission);
        let opts = TreeOptions {
            log2_res: 4,
            supersample: false,
            prune: Prune::None,
        };
        for (rank, cells) in [(3, Cells::Tree3(4)), (4, Cells::Tree4(4))] {
            let t = if rank == 3 {
                TensorTree::from_fn_rank3(c, &opts, |i, o| m.eval(i, o)).unwrap()
            } else {
                TensorTree::from_fn_rank4(c, &opts, |i, o| m.eval(i, o)).unwrap()
            };
            let q = Quantized { model: &m, cells };
            for k in 0..50 {
                let i = Angles::new((k * 7 % 80) as f64 + 1.0, (k * 41 % 360) as f64).dir();
                let o =
                    Angles::new(180.0 - ((k * 13 % 80) as f64 + 2.0), (k * 97 % 360) as f64).dir();
                let (a, b) = (t.eval(i, o), q.eval(i, o));
                assert!(
                    (a - b).abs() <= 1e-4 * a.abs().max(1e-3),
                    "rank {rank}, {} -> {}: tree {a}, quantized {b}",
                    i.angles(),
                    o.angles()
                );
            }
        }
    }
}
