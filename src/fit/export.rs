//! Sampling any model into a RADIANCE tensor tree XML: how a Walter fit, a Ward interpolant
//! or any analytic model gets the LBNL XML every goniod model carries.
//!
//! This is the one path from a model to trees: [`trees_with`] builds one tree per component
//! from a per-component evaluator, so a model with a faster evaluator than
//! [`Bsdf::eval`] (the Ward interpolant shares each incident cell's interpolated lobes
//! across the builder's boxes, `fit::ward::output`) uses the same builder, error type and
//! XML wrapping as everything else.

use crate::bsdf::ttree::{Sampling, TensorTree, TreeOptions};
use crate::bsdf::{Bsdf, Component, Dir};
use crate::formats::xml::{self, Metadata, XmlBsdf};

/// Why no tree could be made.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("the model has no component with data; there is no tree to write")]
    Empty,
    #[error("building the {component} tree: {message}")]
    Tree {
        component: Component,
        message: String,
    },
    #[error("assembling the XML: {0}")]
    Xml(String),
}

/// One tree per component in `components` (rank 3 or 4), each sampled from the function
/// `eval_for(component)` returns, with goniod's own [`Sampling::CellCentres`].
pub fn trees_with<E, F>(
    components: &[Component],
    rank: u32,
    opts: &TreeOptions,
    eval_for: E,
) -> Result<Vec<(Component, TensorTree)>, ExportError>
where
    E: Fn(Component) -> F,
    F: Fn(Dir, Dir) -> f64 + Sync,
{
    trees_sampled(components, rank, opts, Sampling::CellCentres, eval_for)
}

/// As [`trees_with`], with the sampling chosen: [`Sampling::Radiance`] for an analytic model
/// whose tree must match what `bsdf2ttree -f` builds from the model's .cal file.
pub fn trees_sampled<E, F>(
    components: &[Component],
    rank: u32,
    opts: &TreeOptions,
    sampling: Sampling,
    eval_for: E,
) -> Result<Vec<(Component, TensorTree)>, ExportError>
where
    E: Fn(Component) -> F,
    F: Fn(Dir, Dir) -> f64 + Sync,
{
    if components.is_empty() {
        return Err(ExportError::Empty);
    }
    let mut trees = Vec::with_capacity(components.len());
    for &c in components {
        let f = eval_for(c);
        let rank = if rank == 4 { 4 } else { 3 };
        let t = TensorTree::from_fn_sampled(rank, c, opts, sampling, f).map_err(|e| {
            ExportError::Tree {
                component: c,
                message: e.to_string(),
            }
        })?;
        trees.push((c, t));
    }
    Ok(trees)
}

/// Wraps trees as an LBNL XML document.
pub fn trees_xml(
    meta: &Metadata,
    trees: Vec<(Component, TensorTree)>,
) -> Result<XmlBsdf, ExportError> {
    XmlBsdf::new_ttree(meta, trees).map_err(|e| ExportError::Xml(e.to_string()))
}

/// One tree per component the model holds (rank 3 for isotropic models, 4 otherwise), at
/// `2^log2_res` cells per dimension, wrapped as an LBNL XML document.
///
/// The model is sampled as `bsdf2ttree -t3`/`-t4 -g log2_res` samples a function
/// ([`Sampling::Radiance`], default pruning at the 90th percentile), so an analytic model's
/// tree is the one RADIANCE builds from its .cal file (the Walter fit's `--ttree`, job and
/// comparison trees).
pub fn tensor_tree_xml(
    model: &dyn Bsdf,
    rank: u32,
    log2_res: u32,
    meta: &Metadata,
) -> Result<XmlBsdf, ExportError> {
    let opts = TreeOptions {
        log2_res,
        ..TreeOptions::default()
    };
    let trees = trees_sampled(&model.components(), rank, &opts, Sampling::Radiance, |_| {
        |i: Dir, o: Dir| model.eval(i, o)
    })?;
    trees_xml(meta, trees)
}

/// As [`tensor_tree_xml`], serialised.
pub fn tensor_tree_xml_text(
    model: &dyn Bsdf,
    rank: u32,
    log2_res: u32,
    meta: &Metadata,
) -> Result<String, ExportError> {
    Ok(xml::to_string(&tensor_tree_xml(
        model, rank, log2_res, meta,
    )?))
}
