//! Sampling any model into a RADIANCE tensor tree XML: how a Walter fit (or any analytic
//! model) gets the LBNL XML every goniod model carries.

use crate::bsdf::ttree::{TensorTree, TreeOptions};
use crate::bsdf::{Bsdf, Component};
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

/// One tree per component the model holds (rank 3 for isotropic models, 4 otherwise), at
/// `2^log2_res` cells per dimension, wrapped as an LBNL XML document.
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
    let mut trees = Vec::new();
    for c in model.components() {
        let f = |i, o| model.eval(i, o);
        let t = if rank == 4 {
            TensorTree::from_fn_rank4(c, &opts, f)
        } else {
            TensorTree::from_fn_rank3(c, &opts, f)
        }
        .map_err(|e| ExportError::Tree {
            component: c,
            message: e.to_string(),
        })?;
        trees.push((c, t));
    }
    if trees.is_empty() {
        return Err(ExportError::Empty);
    }
    XmlBsdf::new_ttree(meta, trees).map_err(|e| ExportError::Xml(e.to_string()))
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
