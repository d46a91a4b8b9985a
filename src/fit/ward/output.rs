//! Writing a [`WardModel`] as RADIANCE tensor trees and Klems matrices.
//!
//! The model is a [`Bsdf`], so a tree is "sample the model with the foundation's builder",
//! through the same path as every other model (`fit::export::tensor_tree_xml`; the builder
//! evaluates in bounded boxes, never a dense 2^7 rank-4 array). What this module adds is the
//! choice of rank and resolution, a per-incident-cell cache of interpolated lobes
//! ([`CellFields`]), and the Klems matrix with stratified sampling inside each patch pair
//! (the foundation's `KlemsMatrix::from_fn` samples centres only).

use super::field::LobeField;
use super::interp::WardModel;
use super::mesh::Symmetry;
use crate::bsdf::geom::{Component, Dir};
use crate::bsdf::shirley_chiu;
use crate::bsdf::ttree::{Prune, Sampling, TensorTree};
use crate::bsdf::Bsdf;
use crate::fit::export::{self, Evaluator, ExportError, TreeSource, TreeSpec};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use thread_local::ThreadLocal;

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

/// Memory the incident-cell cache may hold per component (bytes); cells beyond it are
/// interpolated per call as without the cache (same values, more time).
pub const CELL_CACHE_BYTES: usize = 1 << 30;

/// A cell's builder direction and its interpolated lobes.
type SharedField = (Dir, Arc<LobeField>);

/// The interpolated lobes of every incident cell of a tree, each computed once and shared.
///
/// The tree builder evaluates the grid in boxes: at `-g 6` a rank-4 box holds 32 x 32
/// incident cells by 32 x 32 outgoing cells, so every incident cell appears in four boxes
/// (and in twice as many when the pruning threshold needs a second pass), and the per-thread
/// cache of [`WardModel::lobes_at`] interpolated it again in each. Here each cell's field is
/// made once, on first use, by whichever thread gets there (boxes run in parallel), and kept
/// for the other boxes, within [`CELL_CACHE_BYTES`].
pub struct CellFields<'m> {
    model: &'m WardModel,
    component: Component,
    rank: u32,
    n: usize,
    floor: f64,
    slots: Vec<OnceLock<Option<SharedField>>>,
    budget: AtomicUsize,
    /// Per thread, the last incident vector's bits and its cell: the builder calls with one
    /// incident direction for a whole outgoing box, and finding the cell (an `atan2`) was a
    /// tenth of a rank-4 tree.
    last: ThreadLocal<Cell<Option<LastCell>>>,
}

/// An incident vector's bits and the incident cell it is the centre of (if any).
type LastCell = ([u64; 3], Option<usize>);

impl<'m> CellFields<'m> {
    pub fn new(model: &'m WardModel, component: Component, rank: u32, log2_res: u32) -> Self {
        let n = 1usize << log2_res;
        let cells = if rank == 4 { n * n } else { n };
        CellFields {
            model,
            component,
            rank,
            n,
            floor: model.floor(component),
            slots: (0..cells).map(|_| OnceLock::new()).collect(),
            budget: AtomicUsize::new(CELL_CACHE_BYTES),
            last: ThreadLocal::new(),
        }
    }

    /// The incident cell the builder's incident direction `i` is the centre of (the inverse
    /// of its incident mapping: rank 3 `0.5 - 0.5 sin theta`, rank 4 the Shirley-Chiu square
    /// of the reversed vector).
    fn cell_of(&self, i: Dir) -> Option<usize> {
        let n = self.n as f64;
        let clamp = |x: f64| ((x * n).floor().max(0.0) as usize).min(self.n - 1);
        if self.rank == 3 {
            let st = (i.x() * i.x() + i.y() * i.y()).sqrt();
            Some(clamp(0.5 - 0.5 * st))
        } else {
            let (sx, sy) = shirley_chiu::disk_to_square(-i.x(), -i.y());
            (sx.is_finite() && sy.is_finite()).then(|| clamp(sx) * self.n + clamp(sy))
        }
    }

    /// The model's BSDF for `(i, o)`: from the cell's shared field when `i` is the cell's
    /// builder direction, else exactly as [`WardModel::eval`].
    pub fn eval(&self, i: Dir, o: Dir) -> f64 {
        if Component::of(i, o) != self.component {
            return self.model.eval(i, o);
        }
        let key = [i.x().to_bits(), i.y().to_bits(), i.z().to_bits()];
        let last = self.last.get_or_default();
        let cell = match last.get() {
            Some((bits, cell)) if bits == key => cell,
            _ => {
                let cell = self.cell_of(i);
                last.set(Some((key, cell)));
                cell
            }
        };
        let Some(k) = cell else {
            return self.model.eval(i, o);
        };
        let slot = self.slots[k].get_or_init(|| {
            let field = self.model.lobes_at(self.component, i);
            let bytes = field.bytes();
            let left = self
                .budget
                .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |b| {
                    b.checked_sub(bytes)
                });
            left.is_ok().then_some((i, field))
        });
        match slot {
            Some((d, field)) if d.vec() == i.vec() => field.bsdf(o, self.floor),
            _ => self.model.eval(i, o),
        }
    }

    /// How many cells hold a shared field.
    pub fn filled(&self) -> usize {
        self.slots
            .iter()
            .filter(|s| matches!(s.get(), Some(Some(_))))
            .count()
    }
}

/// The tree pruning an option names, for the CLI and the daemon's jobs alike:
/// `radiance` (rttree_reduce's 90th-percentile rule), `none`, or `error:REL` (no value moves
/// by more than REL relative); case-insensitive.
pub fn parse_prune(s: &str) -> Result<Prune, String> {
    let s = s.trim();
    if s.eq_ignore_ascii_case("radiance") {
        return Ok(Prune::Percentile(90.0));
    }
    if s.eq_ignore_ascii_case("none") {
        return Ok(Prune::None);
    }
    let prefix = s.get(..6).filter(|p| p.eq_ignore_ascii_case("error:"));
    if let (Some(_), Some(r)) = (prefix, s.get(6..)) {
        return match r.trim().parse::<f64>() {
            Ok(rel) if rel.is_finite() && rel >= 0.0 => Ok(Prune::MaxError { rel, abs: 1e-4 }),
            _ => Err(format!("error:REL needs a number >= 0, got `{r}`")),
        };
    }
    Err(format!("must be radiance, none or error:REL, got `{s}`"))
}

/// The tree rank an option names: `auto` (`None`: chosen from the model), 3 or 4.
pub fn parse_rank(s: &str) -> Result<Option<u32>, String> {
    match s.trim() {
        a if a.eq_ignore_ascii_case("auto") => Ok(None),
        "3" => Ok(Some(3)),
        "4" => Ok(Some(4)),
        o => Err(format!("must be 3, 4 or auto, got `{o}`")),
    }
}

/// Largest `-g` for a rank: a rank-4 tree at 2^9 cells per dimension would hold 2^36 values.
/// Where the rank is not known yet (`auto`), the smaller bound.
pub fn max_resolution(rank: Option<u32>) -> u32 {
    match rank {
        Some(3) => 10,
        _ => 8,
    }
}

/// The resolution an option names: `auto` (`None`: chosen from the model) or
/// `1..=max_resolution(rank)`.
pub fn parse_resolution(s: &str, rank: Option<u32>) -> Result<Option<u32>, String> {
    let s = s.trim();
    if s.eq_ignore_ascii_case("auto") {
        return Ok(None);
    }
    let max = max_resolution(rank);
    match s.parse::<u32>() {
        Ok(n) if (1..=max).contains(&n) => Ok(Some(n)),
        _ => Err(format!("must be 1..={max} or auto, got `{s}`")),
    }
}

/// The Ward interpolant as a tree source: each component's incident cells interpolated once
/// ([`CellFields`]) when sampled at cell centres, else through [`WardModel::eval`].
impl TreeSource for WardModel {
    fn tree_components(&self) -> Vec<Component> {
        self.components()
    }
    fn evaluator(&self, c: Component, spec: &TreeSpec) -> Evaluator<'_> {
        if spec.sampling != Sampling::CellCentres {
            return Box::new(move |i: Dir, o: Dir| self.eval(i, o));
        }
        let cells = CellFields::new(self, c, spec.rank, spec.opts.log2_res);
        Box::new(move |i: Dir, o: Dir| cells.eval(i, o))
    }
}

/// One tree per measured component, each incident cell interpolated once ([`CellFields`]).
pub fn tensor_trees(
    model: &WardModel,
    rank: u32,
    log2_res: u32,
    prune: Prune,
) -> Result<Vec<(Component, TensorTree)>, ExportError> {
    export::tensor_trees(model, &TreeSpec::cells(rank, log2_res, prune))
}

/// As [`tensor_trees`] without the incident-cell cache: every evaluation goes through
/// [`WardModel::eval`] (for tests and the with/without benchmark).
pub fn tensor_trees_uncached(
    model: &WardModel,
    rank: u32,
    log2_res: u32,
    prune: Prune,
) -> Result<Vec<(Component, TensorTree)>, ExportError> {
    let model: &dyn Bsdf = model;
    export::tensor_trees(model, &TreeSpec::cells(rank, log2_res, prune))
}

// The Klems writer lives in its own module; re-exported so `output::klems_*` keeps working.
pub use super::klems_out::{klems_matrix, klems_xml, klems_xml_on};

#[cfg(test)]
mod option_tests {
    use super::*;

    #[test]
    fn prune_rank_and_resolution_parse_the_same_for_every_caller() {
        assert_eq!(parse_prune("Radiance"), Ok(Prune::Percentile(90.0)));
        assert_eq!(parse_prune(" NONE "), Ok(Prune::None));
        assert_eq!(
            parse_prune("Error:0.05"),
            Ok(Prune::MaxError {
                rel: 0.05,
                abs: 1e-4
            })
        );
        assert!(parse_prune("error:-1").is_err());
        assert!(parse_prune("error:x").is_err());
        assert!(parse_prune("median").is_err());
        assert_eq!(parse_rank("AUTO"), Ok(None));
        assert_eq!(parse_rank("4"), Ok(Some(4)));
        assert!(parse_rank("5").is_err());
        assert_eq!(parse_resolution("10", Some(3)), Ok(Some(10)));
        assert!(parse_resolution("9", Some(4)).is_err());
        assert!(parse_resolution("9", None).is_err());
        assert_eq!(parse_resolution("auto", Some(4)), Ok(None));
        assert!(parse_resolution("0", Some(3)).is_err());
    }
}
