//! Reading: LBNL XML text to an [`XmlBsdf`], every block interpreted, errors naming the
//! element and line.

use super::dom::{self, Content, Document, Element};
use super::*;

pub(super) fn field(file: &str, e: &Element, msg: impl Into<String>) -> XmlError {
    XmlError::Field {
        file: file.to_string(),
        line: e.line,
        element: e.local_name().to_string(),
        msg: msg.into(),
    }
}

/// Reads an XML BSDF from text; `name` (usually the file name) is used in error messages.
pub fn read(text: &str, name: &str) -> Result<XmlBsdf, XmlError> {
    let doc = dom::parse(text).map_err(|e| XmlError::Syntax {
        file: name.to_string(),
        line: e.line,
        msg: e.msg,
    })?;
    XmlBsdf::from_document(doc, name, None)
}

/// Parses whitespace/comma separated numbers, naming the line of a bad one.
pub(super) fn parse_numbers(e: &Element, file: &str) -> Result<Vec<f64>, XmlError> {
    let text = e.text();
    let mut out = Vec::new();
    let mut line = e.line;
    for l in text.split('\n') {
        for w in l.split(|c: char| c.is_whitespace() || c == ',') {
            if w.is_empty() {
                continue;
            }
            let v: f64 = w.parse().map_err(|_| XmlError::Field {
                file: file.to_string(),
                line,
                element: e.local_name().to_string(),
                msg: format!("'{w}' is not a number"),
            })?;
            if !v.is_finite() {
                return Err(XmlError::Field {
                    file: file.to_string(),
                    line,
                    element: e.local_name().to_string(),
                    msg: format!("value '{w}' is not finite"),
                });
            }
            out.push(v);
        }
        line += 1;
    }
    Ok(out)
}

/// Reads an `AngleBasis` definition: blocks with `ThetaBounds` and `nPhis`, or a standard name.
pub(super) fn parse_basis(e: &Element, file: &str) -> Result<KlemsBasis, XmlError> {
    let name = e
        .child_text("AngleBasisName")
        .ok_or_else(|| field(file, e, "no AngleBasisName"))?;
    let blocks: Vec<&Element> = e.children_named("AngleBasisBlock").collect();
    if blocks.is_empty() {
        return KlemsBasis::by_name(&name).ok_or_else(|| {
            field(
                file,
                e,
                format!("unknown angle basis '{name}' without blocks"),
            )
        });
    }
    let mut rings = Vec::new();
    for b in blocks {
        let num = |el: Option<&Element>, what: &str| -> Result<f64, XmlError> {
            let el = el.ok_or_else(|| field(file, b, format!("no {what}")))?;
            let t = el.text();
            t.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| field(file, el, format!("'{}' is not a number", t.trim())))
        };
        let bounds = b.child("ThetaBounds");
        let lo = num(
            bounds.and_then(|x| x.child("LowerTheta")),
            "ThetaBounds/LowerTheta",
        )?;
        let hi = num(
            bounds.and_then(|x| x.child("UpperTheta")),
            "ThetaBounds/UpperTheta",
        )?;
        let n = num(b.child("nPhis"), "nPhis")?;
        if n < 1.0 || n.fract() != 0.0 || n > 100_000.0 {
            return Err(field(file, b, format!("nPhis {n} is not a patch count")));
        }
        rings.push(Ring {
            theta_min: lo,
            theta_max: hi,
            n_phi: n as usize,
        });
    }
    KlemsBasis::from_rings(&name, rings).map_err(|err| field(file, e, err.to_string()))
}

/// Path (child indices) of the first descendant chain `names` from `e`.
pub(super) fn find_path(e: &Element, names: &[&str]) -> Option<Vec<usize>> {
    let mut path = Vec::new();
    let mut cur = e;
    for n in names {
        let (i, next) = cur.children.iter().enumerate().find_map(|(i, c)| match c {
            Content::Element(x) if x.local_name() == *n => Some((i, x)),
            _ => None,
        })?;
        path.push(i);
        cur = next;
    }
    Some(path)
}

impl XmlBsdf {
    /// Interprets a parsed document. With `supplied`, the data of each block (in document
    /// order) is taken from it instead of from the `ScatteringData` text (used by the `new_*`
    /// constructors, whose template has empty data). The steps (bases, then each block's
    /// component and data) are named helpers; what stays here is the walk over the layers in
    /// document order with the file's line numbers for its errors.
    pub(super) fn from_document(
        doc: Document,
        file: &str,
        supplied: Option<Vec<BlockData>>,
    ) -> Result<XmlBsdf, XmlError> {
        let root = &doc.root;
        if root.local_name() != "WindowElement" {
            return Err(field(file, root, "the root element is not <WindowElement>"));
        }
        let layer_path = find_path(root, &["Optical", "Layer"])
            .ok_or_else(|| field(file, root, "no Optical/Layer"))?;
        let layer = root
            .at_path(&layer_path)
            .ok_or_else(|| field(file, root, "no Optical/Layer"))?;
        let dd = layer
            .child("DataDefinition")
            .ok_or_else(|| field(file, layer, "no DataDefinition"))?;
        let ids = dd
            .child("IncidentDataStructure")
            .ok_or_else(|| field(file, dd, "no IncidentDataStructure"))?;
        let structure = Structure::parse(&ids.text()).ok_or_else(|| {
            field(
                file,
                ids,
                format!(
                    "'{}' is not Columns, Rows, TensorTree3 or TensorTree4",
                    ids.text().trim()
                ),
            )
        })?;
        let bases = if structure.is_tree() {
            Bases(Vec::new())
        } else {
            Bases(
                dd.children_named("AngleBasis")
                    .map(|ab| parse_basis(ab, file))
                    .collect::<Result<_, _>>()?,
            )
        };
        let mut supplied = supplied.map(|v| v.into_iter());
        let mut blocks = Vec::new();
        for (wi, wc) in layer.children.iter().enumerate() {
            let Content::Element(wd) = wc else { continue };
            if wd.local_name() != "WavelengthData" {
                continue;
            }
            let band = wd
                .child_text("Wavelength")
                .ok_or_else(|| field(file, wd, "no Wavelength"))?;
            for (bi, bc) in wd.children.iter().enumerate() {
                let Content::Element(blk) = bc else { continue };
                if blk.local_name() != "WavelengthDataBlock" {
                    continue;
                }
                let component = block_component(blk, file)?;
                let (si, sd) = blk
                    .children
                    .iter()
                    .enumerate()
                    .find_map(|(i, c)| match c {
                        Content::Element(x) if x.local_name() == "ScatteringData" => Some((i, x)),
                        _ => None,
                    })
                    .ok_or_else(|| field(file, blk, "no ScatteringData"))?;
                let mut path = layer_path.clone();
                path.extend([wi, bi, si]);
                let at = BlockAt {
                    file,
                    band: &band,
                    component,
                };
                let data = if let Some(it) = supplied.as_mut() {
                    it.next()
                        .ok_or_else(|| XmlError::Invalid("fewer data than blocks".into()))?
                } else if structure.is_tree() {
                    BlockData::Tree(tree_data(sd, structure, &at)?)
                } else {
                    BlockData::Klems(klems_data(blk, sd, structure, &bases, &at)?)
                };
                blocks.push(DataBlock {
                    band: band.clone(),
                    component,
                    data,
                    path,
                });
            }
        }
        if blocks.is_empty() {
            return Err(field(file, layer, "no WavelengthData blocks"));
        }
        Ok(XmlBsdf {
            doc,
            structure,
            blocks,
            klems_digits: None,
        })
    }
}

/// The angle bases a Klems document defines, looked up by name (the standard Klems bases by
/// name too, where the document does not define them).
struct Bases(Vec<KlemsBasis>);

impl Bases {
    fn named(&self, name: &str, file: &str, e: &Element) -> Result<KlemsBasis, XmlError> {
        self.0
            .iter()
            .find(|b| b.name() == name.trim())
            .cloned()
            .or_else(|| KlemsBasis::by_name(name))
            .ok_or_else(|| {
                field(
                    file,
                    e,
                    format!("angle basis '{}' is not defined", name.trim()),
                )
            })
    }
}

/// Where a data block is, for its error messages.
struct BlockAt<'a> {
    file: &'a str,
    band: &'a str,
    component: Component,
}

/// A block's WINDOW direction, with its data type checked to be a BSDF.
fn block_component(blk: &Element, file: &str) -> Result<Component, XmlError> {
    let dir_el = blk
        .child("WavelengthDataDirection")
        .ok_or_else(|| field(file, blk, "no WavelengthDataDirection"))?;
    let component = Component::from_xml_direction(&dir_el.text()).ok_or_else(|| {
        field(
            file,
            dir_el,
            format!("'{}' is not a WINDOW direction", dir_el.text().trim()),
        )
    })?;
    if let Some(t) = blk.child("ScatteringDataType") {
        let t = t.text();
        if !matches!(t.trim(), "BTDF" | "BRDF" | "BSDF") {
            return Err(field(
                file,
                blk,
                format!("ScatteringDataType '{}' is not a BSDF", t.trim()),
            ));
        }
    }
    Ok(component)
}

/// A tensor tree's `ScatteringData`, with a syntax error's own line.
fn tree_data(sd: &Element, structure: Structure, at: &BlockAt<'_>) -> Result<TensorTree, XmlError> {
    let rank = if structure == Structure::TensorTree3 {
        3
    } else {
        4
    };
    TensorTree::parse_at(&sd.text(), rank, sd.line).map_err(|e| {
        let (line, msg) = match e {
            crate::bsdf::ttree::TreeError::Syntax { line, msg } => (line, msg),
            other => (sd.line, other.to_string()),
        };
        XmlError::Field {
            file: at.file.to_string(),
            line,
            element: "ScatteringData".into(),
            msg: format!("{} ({}): {msg}", at.component.xml_direction(), at.band),
        }
    })
}

/// A Klems block's matrix, stored column-major by incident patch whichever order the text runs in.
fn klems_data(
    blk: &Element,
    sd: &Element,
    structure: Structure,
    bases: &Bases,
    at: &BlockAt<'_>,
) -> Result<KlemsMatrix, XmlError> {
    let file = at.file;
    let col = blk
        .child_text("ColumnAngleBasis")
        .ok_or_else(|| field(file, blk, "no ColumnAngleBasis"))?;
    let row = blk
        .child_text("RowAngleBasis")
        .ok_or_else(|| field(file, blk, "no RowAngleBasis"))?;
    // Incident patches are the columns' basis, outgoing the rows', whichever order the text
    // runs in.
    let ib = bases.named(&col, file, blk)?;
    let ob = bases.named(&row, file, blk)?;
    let vals = parse_numbers(sd, file)?;
    let (ni, no) = (ib.len(), ob.len());
    if ni.checked_mul(no) != Some(vals.len()) {
        return Err(field(
            file,
            sd,
            format!(
                "{} ({}): {} values, expected {no} x {ni}",
                at.component.xml_direction(),
                at.band,
                vals.len(),
            ),
        ));
    }
    let vals = if structure == Structure::Rows {
        let mut t = vec![0.0; ni * no];
        for i in 0..ni {
            for o in 0..no {
                t[o * ni + i] = vals[i * no + o];
            }
        }
        t
    } else {
        vals
    };
    KlemsMatrix::new(ib, ob, vals)
        .ok_or_else(|| field(file, sd, "value count does not match the bases"))
}
