//! Model to RADIANCE tensor-tree XML: the one path every goniod model takes to the LBNL XML
//! it carries (a Walter fit, a Ward interpolant, any analytic model), with one error type.
//!
//! [`tensor_tree_xml`] is the entry point: a [`TreeSource`] (any [`Bsdf`] through its `eval`,
//! or a model with a faster per-component evaluator: the Ward interpolant shares each
//! incident cell's interpolated lobes across the builder's boxes, `fit::ward::output`) is
//! sampled as a [`TreeSpec`] says, one tree per component, and wrapped as XML.
//! [`trees_with`] and [`trees_sampled`] are the builder underneath, for a caller that holds
//! an evaluator rather than a model.

use crate::bsdf::ttree::{Prune, Sampling, TensorTree, TreeOptions};
use crate::bsdf::{Bsdf, Component, Dir};
use crate::formats::xml::{self, Metadata, XmlBsdf};

/// Why no tree (or Klems matrix) could be made.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("the model has no component with data; there is nothing to write")]
    Empty,
    #[error("building the {component} tree: {message}")]
    Tree {
        component: Component,
        message: String,
    },
    #[error("assembling the XML: {0}")]
    Xml(String),
}

/// How a model is sampled into trees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TreeSpec {
    /// 3 (isotropic) or 4; anything but 4 builds rank 3.
    pub rank: u32,
    pub opts: TreeOptions,
    pub sampling: Sampling,
}

impl TreeSpec {
    /// As `bsdf2ttree -t3`/`-t4 -g log2_res` samples a function ([`Sampling::Radiance`],
    /// default pruning at the 90th percentile), so an analytic model's tree is the one
    /// RADIANCE builds from its .cal file (the Walter fit's `--ttree`, job and comparison
    /// trees).
    pub fn radiance(rank: u32, log2_res: u32) -> TreeSpec {
        TreeSpec {
            rank,
            opts: TreeOptions {
                log2_res,
                ..TreeOptions::default()
            },
            sampling: Sampling::Radiance,
        }
    }

    /// goniod's own sampling ([`Sampling::CellCentres`], steep cells super-sampled), pruned
    /// as `prune` says (the Ward route's trees).
    pub fn cells(rank: u32, log2_res: u32, prune: Prune) -> TreeSpec {
        TreeSpec {
            rank,
            opts: TreeOptions {
                log2_res,
                supersample: true,
                prune,
            },
            sampling: Sampling::CellCentres,
        }
    }
}

/// A per-component evaluator the tree builder samples.
pub type Evaluator<'a> = Box<dyn Fn(Dir, Dir) -> f64 + Sync + 'a>;

/// A model the tree builder can sample.
pub trait TreeSource {
    /// The components to build a tree for.
    fn tree_components(&self) -> Vec<Component>;
    /// The function sampled for component `c` under `spec`.
    fn evaluator(&self, c: Component, spec: &TreeSpec) -> Evaluator<'_>;
}

/// Any model, sampled through [`Bsdf::eval`].
impl TreeSource for dyn Bsdf + '_ {
    fn tree_components(&self) -> Vec<Component> {
        self.components()
    }
    fn evaluator(&self, _: Component, _: &TreeSpec) -> Evaluator<'_> {
        Box::new(move |i: Dir, o: Dir| self.eval(i, o))
    }
}

/// How far a tree build is: `(done, total)` components, called before each component's
/// tree and once after the last (a job reports it as its `tree` stage).
pub type TreeProgress<'a> = dyn Fn(usize, usize) + 'a;

/// One tree per component of `model`, sampled as `spec` says.
pub fn tensor_trees<M: TreeSource + ?Sized>(
    model: &M,
    spec: &TreeSpec,
) -> Result<Vec<(Component, TensorTree)>, ExportError> {
    tensor_trees_reporting(model, spec, &|_, _| {})
}

/// As [`tensor_trees`], telling `tree` how far it is.
pub fn tensor_trees_reporting<M: TreeSource + ?Sized>(
    model: &M,
    spec: &TreeSpec,
    tree: &TreeProgress<'_>,
) -> Result<Vec<(Component, TensorTree)>, ExportError> {
    trees_reporting(
        &model.tree_components(),
        spec.rank,
        &spec.opts,
        spec.sampling,
        |c| model.evaluator(c, spec),
        tree,
    )
}

/// One tree per component of `model`, sampled as `spec` says, wrapped as an LBNL XML
/// document.
pub fn tensor_tree_xml<M: TreeSource + ?Sized>(
    model: &M,
    spec: &TreeSpec,
    meta: &Metadata,
) -> Result<XmlBsdf, ExportError> {
    tensor_tree_xml_reporting(model, spec, meta, &|_, _| {})
}

/// As [`tensor_tree_xml`], telling `tree` how far it is.
pub fn tensor_tree_xml_reporting<M: TreeSource + ?Sized>(
    model: &M,
    spec: &TreeSpec,
    meta: &Metadata,
    tree: &TreeProgress<'_>,
) -> Result<XmlBsdf, ExportError> {
    trees_xml(meta, tensor_trees_reporting(model, spec, tree)?)
}

/// As [`tensor_tree_xml`], serialised.
pub fn tensor_tree_xml_text<M: TreeSource + ?Sized>(
    model: &M,
    spec: &TreeSpec,
    meta: &Metadata,
) -> Result<String, ExportError> {
    Ok(xml::to_string(&tensor_tree_xml(model, spec, meta)?))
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
    trees_reporting(components, rank, opts, sampling, eval_for, &|_, _| {})
}

/// As [`trees_sampled`], telling `tree` how far it is. Each component's evaluator is made
/// just before its tree, so one component's caches are freed before the next is built.
fn trees_reporting<E, F>(
    components: &[Component],
    rank: u32,
    opts: &TreeOptions,
    sampling: Sampling,
    eval_for: E,
    tree: &TreeProgress<'_>,
) -> Result<Vec<(Component, TensorTree)>, ExportError>
where
    E: Fn(Component) -> F,
    F: Fn(Dir, Dir) -> f64 + Sync,
{
    if components.is_empty() {
        return Err(ExportError::Empty);
    }
    let mut trees = Vec::with_capacity(components.len());
    for (k, &c) in components.iter().enumerate() {
        tree(k, components.len());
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
    tree(components.len(), components.len());
    Ok(trees)
}

/// Wraps trees as an LBNL XML document.
pub fn trees_xml(
    meta: &Metadata,
    trees: Vec<(Component, TensorTree)>,
) -> Result<XmlBsdf, ExportError> {
    XmlBsdf::new_ttree(meta, trees).map_err(|e| ExportError::Xml(e.to_string()))
}
