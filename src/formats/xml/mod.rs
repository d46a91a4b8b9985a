//! LBNL/WINDOW XML BSDF files: Klems matrices (`Columns`, `Rows`) and tensor trees
//! (`TensorTree3`, `TensorTree4`), read, evaluated and written exactly as RADIANCE's libBSDF
//! understands them.
//!
//! * [`read`] parses a file into an [`XmlBsdf`]: every `WavelengthData` block (Visible, Solar,
//!   CIE-X/Z, CIE-u/v ...) with its component and data, plus the whole document, so that
//!   elements goniod does not interpret (WINDOW6 thermal fields, material names, geometry)
//!   survive a read/write round trip. Reading is total: malformed input is an [`XmlError`]
//!   naming the element and line, never a panic.
//! * [`XmlBsdf::new_klems`] and [`XmlBsdf::new_ttree`] make a new file from components and
//!   [`Metadata`]; [`write`] / [`to_string`] serialise one.
//! * `impl Bsdf for XmlBsdf` evaluates the photometric (Visible) blocks. With one transmission
//!   block only, the other direction is answered from it with the vectors swapped, as RADIANCE
//!   does.
//!
//! Component names follow WINDOW's table (REFERENCE §2; [`Component::xml_direction`]).

pub mod dom;

use crate::bsdf::geom::{Component, Dir, Hemisphere};
use crate::bsdf::klems::{KlemsBasis, KlemsMatrix, Ring};
use crate::bsdf::ttree::TensorTree;
use crate::bsdf::Bsdf;
use dom::{Content, Document, Element};
use std::collections::HashMap;
use std::fmt::Write as _;

/// Why a file could not be read or made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum XmlError {
    /// Not well-formed XML.
    #[error("{file}:{line}: {msg}")]
    Syntax {
        file: String,
        line: usize,
        msg: String,
    },
    /// Well-formed, but an element's content is wrong.
    #[error("{file}:{line}: <{element}>: {msg}")]
    Field {
        file: String,
        line: usize,
        element: String,
        msg: String,
    },
    /// Inconsistent arguments when making a file.
    #[error("XML BSDF: {0}")]
    Invalid(String),
}

/// How incident data are organised (`IncidentDataStructure`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Structure {
    /// Klems, one text row per outgoing patch.
    Columns,
    /// Klems, one text row per incident patch.
    Rows,
    TensorTree3,
    TensorTree4,
}

impl Structure {
    pub fn as_str(self) -> &'static str {
        match self {
            Structure::Columns => "Columns",
            Structure::Rows => "Rows",
            Structure::TensorTree3 => "TensorTree3",
            Structure::TensorTree4 => "TensorTree4",
        }
    }
    fn parse(s: &str) -> Option<Structure> {
        match s.trim() {
            "Columns" => Some(Structure::Columns),
            "Rows" => Some(Structure::Rows),
            "TensorTree3" => Some(Structure::TensorTree3),
            "TensorTree4" => Some(Structure::TensorTree4),
            _ => None,
        }
    }
    fn is_tree(self) -> bool {
        matches!(self, Structure::TensorTree3 | Structure::TensorTree4)
    }
}

/// The data of one block.
#[derive(Clone, Debug, PartialEq)]
pub enum BlockData {
    Klems(KlemsMatrix),
    Tree(TensorTree),
}

impl BlockData {
    fn eval(&self, i: Dir, o: Dir) -> f64 {
        match self {
            BlockData::Klems(m) => m.eval(i, o),
            BlockData::Tree(t) => t.eval(i, o),
        }
    }
}

/// One `WavelengthDataBlock`: a component in one band.
#[derive(Clone, Debug, PartialEq)]
pub struct DataBlock {
    /// The `Wavelength` text: `Visible`, `Solar`, `CIE-X`, `CIE-Z`, `CIE-u`, `CIE-v`, ...
    pub band: String,
    pub component: Component,
    pub data: BlockData,
    /// Where the block's `ScatteringData` element is in the document.
    path: Vec<usize>,
}

impl DataBlock {
    /// True for the photometric band goniod evaluates.
    pub fn is_visible(&self) -> bool {
        self.band.eq_ignore_ascii_case("Visible") || self.band.eq_ignore_ascii_case("CIE-Y")
    }
}

/// Descriptive fields of a new file (`Material`).
#[derive(Clone, Debug, PartialEq)]
pub struct Metadata {
    pub name: String,
    pub manufacturer: String,
    /// Sample thickness, width and height in millimetres, if known.
    pub thickness_mm: Option<f64>,
    pub width_mm: Option<f64>,
    pub height_mm: Option<f64>,
    /// WINDOW's `DeviceType` (`Other` unless you know better).
    pub device_type: String,
    /// A comment written at the top of the file (provenance).
    pub comment: Option<String>,
    /// What the values are in, when they are not BSDF in 1/sr: written as a second comment at
    /// the top and as the `<Material>`'s `<Comments>` (see [`Metadata::relative`]).
    pub values_note: Option<String>,
}

/// The note a model of relatively calibrated data carries (its `<Comments>` begins with it).
pub const RELATIVE_VALUES_NOTE: &str = "values in relative units: raw detector signal kept \
    without a flux reference (no beam signal or reference standard), not BSDF in 1/sr";

impl Metadata {
    /// The same metadata for a model whose values are in relative units.
    pub fn relative(mut self) -> Metadata {
        self.values_note = Some(RELATIVE_VALUES_NOTE.to_string());
        self
    }

    /// [`Metadata::relative`] when `units` is relative, else unchanged.
    pub fn with_units(self, units: &str) -> Metadata {
        if units == crate::formats::pabopto::calibration::RELATIVE_UNITS {
            self.relative()
        } else {
            self
        }
    }
}

impl Default for Metadata {
    fn default() -> Self {
        Metadata {
            name: "Name".into(),
            manufacturer: "Manufacturer".into(),
            thickness_mm: None,
            width_mm: None,
            height_mm: None,
            device_type: "Other".into(),
            comment: Some(format!("written by goniod {}", env!("CARGO_PKG_VERSION"))),
            values_note: None,
        }
    }
}

/// An XML BSDF file in memory: the document and the data of every block.
#[derive(Clone, Debug, PartialEq)]
pub struct XmlBsdf {
    doc: Document,
    structure: Structure,
    blocks: Vec<DataBlock>,
    /// Significant digits of written Klems values; `None` writes each value as the shortest
    /// text that reads back as the same `f32` (lossless for a file that was read).
    klems_digits: Option<usize>,
}

/// Significant digits of the Klems values in a file goniod makes: RADIANCE's `bsdf2klems`
/// writes 4 (`%.3e`), and 5e-5 relative rounding is far inside every measurement's accuracy
/// (~3 %) and RADIANCE's own lookup perturbation (3e-4).
pub const KLEMS_DIGITS: usize = 4;

fn field(file: &str, e: &Element, msg: impl Into<String>) -> XmlError {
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

/// Writes a file RADIANCE and WINDOW read.
pub fn write(bsdf: &XmlBsdf, out: &mut impl std::io::Write) -> std::io::Result<()> {
    out.write_all(to_string(bsdf).as_bytes())
}

/// The file as a string.
pub fn to_string(bsdf: &XmlBsdf) -> String {
    let by_path: HashMap<&[usize], usize> = bsdf
        .blocks
        .iter()
        .enumerate()
        .map(|(k, b)| (b.path.as_slice(), k))
        .collect();
    let replace = |p: &[usize]| -> Option<String> {
        let k = *by_path.get(p)?;
        Some(scattering_text(
            &bsdf.blocks[k].data,
            bsdf.structure,
            bsdf.klems_digits,
        ))
    };
    let mut out = String::new();
    dom::write(&bsdf.doc, &replace, &mut out);
    out
}

fn scattering_text(data: &BlockData, structure: Structure, digits: Option<usize>) -> String {
    let mut s = String::from("\n");
    match data {
        BlockData::Tree(t) => t.write_text(&mut s),
        BlockData::Klems(m) => {
            let (ni, no) = (m.n_incident(), m.n_outgoing());
            let num = |s: &mut String, v: f64| match digits {
                Some(d) if v.is_finite() => write_significant(s, v, d),
                _ => crate::bsdf::ttree::write_f32(s, v as f32),
            };
            if structure == Structure::Rows {
                for i in 0..ni {
                    for o in 0..no {
                        num(&mut s, m.get(o, i));
                        s.push(if o + 1 < no { '\t' } else { '\n' });
                    }
                }
            } else {
                for o in 0..no {
                    for i in 0..ni {
                        num(&mut s, m.get(o, i));
                        s.push(if i + 1 < ni { '\t' } else { '\n' });
                    }
                }
            }
        }
    }
    s
}

/// Writes `v` rounded to `digits` significant digits in the shorter of plain and exponent
/// notation (`0.2747`, `13.86`, `1.816e-4`, `0`), trailing zeros dropped: the fewest bytes
/// for that precision, which is what makes a Klems file no larger than RADIANCE's
/// fixed-width `%.3e` text. Ties go to plain notation.
pub fn write_significant(out: &mut String, v: f64, digits: usize) {
    if v == 0.0 || !v.is_finite() {
        out.push('0');
        return;
    }
    let sci = format!("{:.*e}", digits.clamp(1, 17) - 1, v);
    let (mant, exp) = sci.split_once('e').unwrap_or((sci.as_str(), "0"));
    let exp: i64 = exp.parse().unwrap_or(0);
    let neg = mant.starts_with('-');
    let mut ds: String = mant.chars().filter(|c| c.is_ascii_digit()).collect();
    while ds.len() > 1 && ds.ends_with('0') {
        ds.pop();
    }
    let mut e_form = String::new();
    e_form.push_str(&ds[..1]);
    if ds.len() > 1 {
        e_form.push('.');
        e_form.push_str(&ds[1..]);
    }
    let _ = write!(e_form, "e{exp}");
    let plain = if exp >= 0 {
        let int = exp as usize + 1;
        if ds.len() <= int {
            format!("{ds}{}", "0".repeat(int - ds.len()))
        } else {
            format!("{}.{}", &ds[..int], &ds[int..])
        }
    } else {
        format!("0.{}{ds}", "0".repeat((-exp - 1) as usize))
    };
    if neg {
        out.push('-');
    }
    out.push_str(if e_form.len() < plain.len() {
        &e_form
    } else {
        &plain
    });
}

/// Parses whitespace/comma separated numbers, naming the line of a bad one.
fn parse_numbers(e: &Element, file: &str) -> Result<Vec<f64>, XmlError> {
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
fn parse_basis(e: &Element, file: &str) -> Result<KlemsBasis, XmlError> {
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
fn find_path(e: &Element, names: &[&str]) -> Option<Vec<usize>> {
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
    /// constructors, whose template has empty data).
    fn from_document(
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
        let mut bases: Vec<KlemsBasis> = Vec::new();
        if !structure.is_tree() {
            for ab in dd.children_named("AngleBasis") {
                bases.push(parse_basis(ab, file)?);
            }
        }
        let basis_named = |name: &str, e: &Element| -> Result<KlemsBasis, XmlError> {
            bases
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
                let data = if let Some(it) = supplied.as_mut() {
                    it.next()
                        .ok_or_else(|| XmlError::Invalid("fewer data than blocks".into()))?
                } else if structure.is_tree() {
                    let rank = if structure == Structure::TensorTree3 {
                        3
                    } else {
                        4
                    };
                    let tree = TensorTree::parse_at(&sd.text(), rank, sd.line).map_err(|e| {
                        let (line, msg) = match e {
                            crate::bsdf::ttree::TreeError::Syntax { line, msg } => (line, msg),
                            other => (sd.line, other.to_string()),
                        };
                        XmlError::Field {
                            file: file.to_string(),
                            line,
                            element: "ScatteringData".into(),
                            msg: format!("{} ({band}): {msg}", component.xml_direction()),
                        }
                    })?;
                    BlockData::Tree(tree)
                } else {
                    let col = blk
                        .child_text("ColumnAngleBasis")
                        .ok_or_else(|| field(file, blk, "no ColumnAngleBasis"))?;
                    let row = blk
                        .child_text("RowAngleBasis")
                        .ok_or_else(|| field(file, blk, "no RowAngleBasis"))?;
                    // Incident patches are the columns' basis, outgoing the rows', whichever
                    // order the text runs in.
                    let ib = basis_named(&col, blk)?;
                    let ob = basis_named(&row, blk)?;
                    let vals = parse_numbers(sd, file)?;
                    let (ni, no) = (ib.len(), ob.len());
                    if ni.checked_mul(no) != Some(vals.len()) {
                        return Err(field(
                            file,
                            sd,
                            format!(
                                "{} ({band}): {} values, expected {no} x {ni}",
                                component.xml_direction(),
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
                    let m = KlemsMatrix::new(ib, ob, vals)
                        .ok_or_else(|| field(file, sd, "value count does not match the bases"))?;
                    BlockData::Klems(m)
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

    /// A new Klems file (`Columns`, Visible band) from one matrix per component.
    pub fn new_klems(
        meta: &Metadata,
        components: Vec<(Component, KlemsMatrix)>,
    ) -> Result<XmlBsdf, XmlError> {
        let mut bases: Vec<KlemsBasis> = Vec::new();
        for (_, m) in &components {
            for b in [&m.incident_basis, &m.outgoing_basis] {
                match bases.iter().find(|x| x.name() == b.name()) {
                    Some(x) if x != b => {
                        return Err(XmlError::Invalid(format!(
                            "two different bases are both named '{}'",
                            b.name()
                        )))
                    }
                    Some(_) => {}
                    None => bases.push(b.clone()),
                }
            }
        }
        let mut dd = String::from("\t\t<IncidentDataStructure>Columns</IncidentDataStructure>\n");
        for b in &bases {
            dd.push_str("\t\t<AngleBasis>\n\t\t\t<AngleBasisName>");
            dom::escape_text(b.name(), &mut dd);
            dd.push_str("</AngleBasisName>\n");
            for r in b.rings() {
                let centre = if r.theta_min == 0.0 {
                    0.0
                } else {
                    0.5 * (r.theta_min + r.theta_max)
                };
                let _ = writeln!(
                    dd,
                    "\t\t\t<AngleBasisBlock>\n\t\t\t\t<Theta>{centre}</Theta>\n\t\t\t\t<nPhis>{}</nPhis>\n\t\t\t\t<ThetaBounds>\n\t\t\t\t\t<LowerTheta>{}</LowerTheta>\n\t\t\t\t\t<UpperTheta>{}</UpperTheta>\n\t\t\t\t</ThetaBounds>\n\t\t\t</AngleBasisBlock>",
                    r.n_phi, r.theta_min, r.theta_max
                );
            }
            dd.push_str("\t\t</AngleBasis>\n");
        }
        let blocks: Vec<(Component, String, BlockData)> = components
            .into_iter()
            .map(|(c, m)| {
                let mut bases_xml = String::from("\t\t\t<ColumnAngleBasis>");
                dom::escape_text(m.incident_basis.name(), &mut bases_xml);
                bases_xml.push_str("</ColumnAngleBasis>\n\t\t\t<RowAngleBasis>");
                dom::escape_text(m.outgoing_basis.name(), &mut bases_xml);
                bases_xml.push_str("</RowAngleBasis>\n");
                (c, bases_xml, BlockData::Klems(m))
            })
            .collect();
        let mut x = Self::from_template(meta, &dd, blocks)?;
        x.klems_digits = Some(KLEMS_DIGITS);
        Ok(x)
    }

    /// Significant digits for writing Klems values (`None`: shortest lossless `f32` text, what
    /// [`read`] sets so that rewriting someone's file keeps every digit it had; new files get
    /// [`KLEMS_DIGITS`]). Clamped to 1..=17.
    pub fn set_klems_digits(&mut self, digits: Option<usize>) {
        self.klems_digits = digits.map(|d| d.clamp(1, 17));
    }

    /// A new tensor-tree file (Visible band) from one tree per component; all trees must have
    /// the same rank.
    pub fn new_ttree(
        meta: &Metadata,
        components: Vec<(Component, TensorTree)>,
    ) -> Result<XmlBsdf, XmlError> {
        let rank = components
            .first()
            .map(|(_, t)| t.rank())
            .ok_or_else(|| XmlError::Invalid("no components".into()))?;
        if components.iter().any(|(_, t)| t.rank() != rank) {
            return Err(XmlError::Invalid("trees of different ranks".into()));
        }
        let dd = format!("\t\t<IncidentDataStructure>TensorTree{rank}</IncidentDataStructure>\n");
        let blocks = components
            .into_iter()
            .map(|(c, t)| {
                (
                    c,
                    "\t\t\t<AngleBasis>LBNL/Shirley-Chiu</AngleBasis>\n".to_string(),
                    BlockData::Tree(t),
                )
            })
            .collect();
        Self::from_template(meta, &dd, blocks)
    }

    fn from_template(
        meta: &Metadata,
        data_definition: &str,
        blocks: Vec<(Component, String, BlockData)>,
    ) -> Result<XmlBsdf, XmlError> {
        let mut seen = Vec::new();
        for (c, _, _) in &blocks {
            if seen.contains(c) {
                return Err(XmlError::Invalid(format!("component {c} given twice")));
            }
            seen.push(*c);
        }
        let esc = |s: &str| {
            let mut o = String::new();
            dom::escape_text(s, &mut o);
            o
        };
        let mut x = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
        if let Some(c) = &meta.comment {
            let _ = writeln!(x, "<!-- {} -->", c.replace("--", "- -"));
        }
        if let Some(n) = &meta.values_note {
            let _ = writeln!(x, "<!-- {} -->", n.replace("--", "- -"));
        }
        x.push_str("<WindowElement xmlns=\"http://windows.lbl.gov\" xmlns:xsi=\"http://www.w3.org/2001/XMLSchema-instance\" xsi:schemaLocation=\"http://windows.lbl.gov/BSDF-v1.4.xsd\">\n<WindowElementType>System</WindowElementType>\n<FileType>BSDF</FileType>\n<Optical>\n<Layer>\n\t<Material>\n");
        let _ = writeln!(x, "\t\t<Name>{}</Name>", esc(&meta.name));
        let _ = writeln!(
            x,
            "\t\t<Manufacturer>{}</Manufacturer>",
            esc(&meta.manufacturer)
        );
        for (tag, v) in [
            ("Thickness", meta.thickness_mm),
            ("Width", meta.width_mm),
            ("Height", meta.height_mm),
        ] {
            if let Some(v) = v {
                if !v.is_finite() || v < 0.0 {
                    return Err(XmlError::Invalid(format!("{tag} {v} mm")));
                }
                let _ = writeln!(x, "\t\t<{tag} unit=\"millimeter\">{v}</{tag}>");
            }
        }
        let _ = writeln!(x, "\t\t<DeviceType>{}</DeviceType>", esc(&meta.device_type));
        if let Some(n) = &meta.values_note {
            let _ = writeln!(x, "\t\t<Comments>{}</Comments>", esc(n));
        }
        x.push_str("\t</Material>\n\t<DataDefinition>\n");
        x.push_str(data_definition);
        x.push_str("\t</DataDefinition>\n");
        for (c, bases, _) in &blocks {
            x.push_str("\t<WavelengthData>\n\t\t<LayerNumber>System</LayerNumber>\n\t\t<Wavelength unit=\"Integral\">Visible</Wavelength>\n\t\t<SourceSpectrum>CIE Illuminant D65 1nm.ssp</SourceSpectrum>\n\t\t<DetectorSpectrum>ASTM E308 1931 Y.dsp</DetectorSpectrum>\n\t\t<WavelengthDataBlock>\n");
            let _ = writeln!(
                x,
                "\t\t\t<WavelengthDataDirection>{}</WavelengthDataDirection>",
                c.xml_direction()
            );
            x.push_str(bases);
            x.push_str("\t\t\t<ScatteringDataType>BTDF</ScatteringDataType>\n\t\t\t<ScatteringData></ScatteringData>\n\t\t</WavelengthDataBlock>\n\t</WavelengthData>\n");
        }
        x.push_str("</Layer>\n</Optical>\n</WindowElement>\n");
        let doc = dom::parse(&x).map_err(|e| XmlError::Invalid(format!("template: {}", e.msg)))?;
        let data = blocks.into_iter().map(|(_, _, d)| d).collect();
        XmlBsdf::from_document(doc, "(new)", Some(data))
    }

    /// Switches a Klems file between `Columns` (one text row per outgoing patch, the default)
    /// and `Rows` (one text row per incident patch) for writing.
    pub fn set_klems_layout(&mut self, structure: Structure) -> Result<(), XmlError> {
        if self.structure.is_tree() || structure.is_tree() {
            return Err(XmlError::Invalid(
                "only Klems files have a Columns/Rows layout".into(),
            ));
        }
        let path = find_path(
            &self.doc.root,
            &[
                "Optical",
                "Layer",
                "DataDefinition",
                "IncidentDataStructure",
            ],
        )
        .ok_or_else(|| XmlError::Invalid("no IncidentDataStructure".into()))?;
        let mut e = &mut self.doc.root;
        for &i in &path {
            e = match e.children.get_mut(i) {
                Some(Content::Element(c)) => c,
                _ => return Err(XmlError::Invalid("no IncidentDataStructure".into())),
            };
        }
        e.children = vec![Content::Text(structure.as_str().to_string())];
        self.structure = structure;
        Ok(())
    }

    /// The document (for fields goniod does not interpret).
    pub fn document(&self) -> &Document {
        &self.doc
    }
    pub fn structure(&self) -> Structure {
        self.structure
    }
    /// Every block, all bands, in document order.
    pub fn blocks(&self) -> &[DataBlock] {
        &self.blocks
    }
    /// Mutable access to the blocks' data (e.g. to replace a matrix); components and bands
    /// stay as they are.
    pub fn block_data_mut(&mut self, k: usize) -> Option<&mut BlockData> {
        self.blocks.get_mut(k).map(|b| &mut b.data)
    }

    /// A `Material` field's trimmed text (`Name`, `Manufacturer`, `ThermalConductivity`, ...).
    pub fn material_field(&self, name: &str) -> Option<String> {
        let p = find_path(&self.doc.root, &["Optical", "Layer", "Material", name])?;
        self.doc
            .root
            .at_path(&p)
            .map(|e| e.text().trim().to_string())
    }

    /// The Visible block of a component, if stored.
    pub fn visible(&self, c: Component) -> Option<&BlockData> {
        self.blocks
            .iter()
            .find(|b| b.component == c && b.is_visible())
            .map(|b| &b.data)
    }

    /// The stored block that answers `c`, and whether the vectors must be swapped
    /// (reciprocity, for a missing transmission direction).
    fn answering(&self, c: Component) -> Option<(&BlockData, bool)> {
        if let Some(d) = self.visible(c) {
            return Some((d, false));
        }
        if c.kind == Hemisphere::Transmission {
            let other = Component::new(c.source.other(), Hemisphere::Transmission);
            return self.visible(other).map(|d| (d, true));
        }
        None
    }
}

impl Bsdf for XmlBsdf {
    fn eval(&self, incident: Dir, outgoing: Dir) -> f64 {
        match self.answering(Component::of(incident, outgoing)) {
            Some((d, false)) => d.eval(incident, outgoing),
            Some((d, true)) => d.eval(outgoing, incident),
            None => 0.0,
        }
    }

    fn components(&self) -> Vec<Component> {
        Component::ALL
            .into_iter()
            .filter(|c| self.visible(*c).is_some())
            .collect()
    }

    fn describe(&self) -> String {
        match self.blocks.first().map(|b| &b.data) {
            Some(BlockData::Klems(m)) => format!(
                "Klems matrix ({}, {} x {} patches)",
                self.structure.as_str(),
                m.n_outgoing(),
                m.n_incident()
            ),
            Some(BlockData::Tree(t)) => {
                let (leaves, values) = t.size();
                format!(
                    "tensor tree rank {} ({leaves} leaves, {values} values in the first block)",
                    t.rank()
                )
            }
            None => "empty XML BSDF".into(),
        }
    }

    fn hemispherical(&self, incident: Dir, kind: Hemisphere) -> f64 {
        let c = Component::new(incident.side(), kind);
        match self.answering(c) {
            Some((BlockData::Klems(m), false)) => m.hemispherical(incident),
            Some((BlockData::Tree(t), false)) => t.hemispherical(incident),
            Some((BlockData::Klems(m), true)) => m.hemispherical_reverse(incident),
            Some((BlockData::Tree(t), true)) => {
                // The stored block's incident side is the query's detector side.
                t.hemispherical_reverse(incident, c.detector().sign())
            }
            None => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::geom::{Angles, Side};
    use crate::bsdf::ttree::{Prune, TreeOptions};

    fn small_klems() -> XmlBsdf {
        let b = KlemsBasis::quarter();
        let c = Component::new(Side::Front, Hemisphere::Transmission);
        let m = KlemsMatrix::from_fn(&b, c, |i, o| {
            0.1 + 0.05 * o.x() * o.x() + 0.01 * i.z().abs()
        });
        let r = Component::new(Side::Back, Hemisphere::Reflection);
        let mr = KlemsMatrix::from_fn(&b, r, |_, o| 0.2 + 0.1 * o.z().abs());
        XmlBsdf::new_klems(&Metadata::default(), vec![(c, m), (r, mr)]).unwrap()
    }

    #[test]
    fn klems_write_read_round_trip() {
        let x = small_klems();
        let text = to_string(&x);
        let y = read(&text, "t.xml").unwrap();
        assert_eq!(y.blocks().len(), 2);
        let i = Angles::new(20.0, 30.0).dir();
        let o = Angles::new(140.0, 10.0).dir();
        // Written with 4 significant digits: within half a unit of the 4th digit.
        assert!((x.eval(i, o) / y.eval(i, o) - 1.0).abs() <= 5e-4);
        // Rewriting a file that was read keeps its digits exactly.
        let again = read(&to_string(&y), "again.xml").unwrap();
        assert_eq!(again.blocks(), y.blocks());
        // Reciprocity for the missing back transmission: vectors swapped.
        let (bi, bo) = (
            Angles::new(160.0, 80.0).dir(),
            Angles::new(30.0, 250.0).dir(),
        );
        assert!((y.eval(bi, bo) - y.eval(bo, bi)).abs() < 1e-12);
        assert!(y.eval(bi, bo) > 0.0);
        // Nothing for the missing front reflection.
        assert_eq!(y.eval(i, Angles::new(20.0, 200.0).dir()), 0.0);
        let skip = |e: &Element| e.local_name() == "ScatteringData";
        assert_eq!(
            dom::canonical(&x.document().root, &skip),
            dom::canonical(&y.document().root, &skip)
        );
    }

    /// `v` as C's `%.3e` (RADIANCE's `bsdf2klems`): `1.816e-04`, `1.386e+01`.
    fn c_e3(v: f64) -> String {
        let r = format!("{v:.3e}");
        let (m, e) = r.split_once('e').unwrap();
        let e: i32 = e.parse().unwrap();
        format!("{m}e{}{:02}", if e < 0 { '-' } else { '+' }, e.abs())
    }

    #[test]
    fn significant_digits_are_shortest_and_round_trip() {
        let w = |v: f64| {
            let mut s = String::new();
            write_significant(&mut s, v, 4);
            s
        };
        assert_eq!(w(0.0), "0");
        assert_eq!(w(0.27471), "0.2747");
        assert_eq!(w(1.8163e-4), "1.816e-4");
        assert_eq!(w(13.8649), "13.86");
        assert_eq!(w(2.5), "2.5");
        assert_eq!(w(12346.0), "12350");
        assert_eq!(w(1.2346e7), "1.235e7");
        assert_eq!(w(1200.0), "1200");
        assert_eq!(w(0.0012), "0.0012");
        assert_eq!(w(0.00012), "1.2e-4");
        assert_eq!(w(-0.5), "-0.5");
        assert_eq!(w(9.99996), "10");
        // Every value reads back within half a unit of the 4th digit, and the text is never
        // longer than C's `%.3e`.
        let mut v = 1.234_567e-9;
        while v < 1e9 {
            for x in [v, -v, v * 1.0001, v * 9.87654] {
                let t = w(x);
                let back: f64 = t.parse().unwrap();
                assert!((back / x - 1.0).abs() <= 5.000_001e-4, "{x} -> {t}");
                assert!(t.len() <= c_e3(x).len(), "{t} vs {}", c_e3(x));
            }
            v *= 1.37;
        }
    }

    #[test]
    fn new_klems_text_is_no_larger_than_radiance_format() {
        let x = small_klems();
        let text = to_string(&x);
        for b in x.blocks() {
            let BlockData::Klems(m) = &b.data else {
                panic!()
            };
            // RADIANCE's layout: one `\t%.3e\n` per value.
            let radiance: usize = m.values().iter().map(|&v| c_e3(v).len() + 2).sum();
            let ours = scattering_text(&b.data, x.structure(), Some(KLEMS_DIGITS)).len();
            assert!(ours <= radiance, "{ours} > {radiance}");
            assert!(text.contains(&scattering_text(&b.data, x.structure(), Some(4))));
        }
        // And every value reads back within half a unit of its 4th digit (<= 5e-4 relative).
        let y = read(&text, "t.xml").unwrap();
        for (a, b) in x.blocks().iter().zip(y.blocks()) {
            let (BlockData::Klems(ma), BlockData::Klems(mb)) = (&a.data, &b.data) else {
                panic!()
            };
            for (p, q) in ma.values().iter().zip(mb.values()) {
                let unit = 10f64.powf(p.abs().log10().floor() - 3.0);
                assert!((p - q).abs() <= 0.5 * unit * (1.0 + 1e-9), "{p} {q}");
                assert!((p - q).abs() <= 5e-4 * p.abs(), "{p} {q}");
            }
        }
    }

    #[test]
    fn rows_and_commas_read_like_columns() {
        let x = small_klems();
        let text = to_string(&x);
        // Rows: the same matrix transposed in the text.
        let BlockData::Klems(m) = &x.blocks()[0].data else {
            panic!()
        };
        let mut rows = String::from("\n");
        for i in 0..m.n_incident() {
            let line: Vec<String> = (0..m.n_outgoing())
                .map(|o| format!("{}", m.get(o, i) as f32))
                .collect();
            rows.push_str(&line.join(", "));
            rows.push('\n');
        }
        let first = text.find("<ScatteringData>").unwrap() + "<ScatteringData>".len();
        let end = first + text[first..].find("</ScatteringData>").unwrap();
        let t2 =
            format!("{}{}{}", &text[..first], rows, &text[end..]).replace(">Columns<", ">Rows<");
        let y = read(&t2, "rows.xml").unwrap();
        let i = Angles::new(40.0, 100.0).dir();
        let o = Angles::new(120.0, 300.0).dir();
        assert!((x.eval(i, o) - y.eval(i, o)).abs() < 1e-6);
    }

    #[test]
    fn tree_file_round_trip_is_exact() {
        let c = Component::new(Side::Front, Hemisphere::Reflection);
        let opts = TreeOptions {
            log2_res: 4,
            supersample: true,
            prune: Prune::Percentile(90.0),
        };
        let t = TensorTree::from_fn_rank3(c, &opts, |_, o| 0.1 + o.z().abs()).unwrap();
        let x = XmlBsdf::new_ttree(&Metadata::default(), vec![(c, t.clone())]).unwrap();
        let y = read(&to_string(&x), "t3.xml").unwrap();
        assert_eq!(y.blocks()[0].data, BlockData::Tree(t));
        assert_eq!(y.structure(), Structure::TensorTree3);
    }

    #[test]
    fn colour_bands_are_kept_and_visible_is_evaluated() {
        // A tree file with CIE-u and CIE-v blocks besides Visible (as RADIANCE writes colour
        // trees), and a comment before the declaration.
        let c = Component::new(Side::Front, Hemisphere::Reflection);
        let t = TensorTree::constant(3, 0.25).unwrap();
        let text = to_string(&XmlBsdf::new_ttree(&Metadata::default(), vec![(c, t)]).unwrap());
        let start = text.find("\t<WavelengthData>").unwrap();
        let end = text.find("</WavelengthData>").unwrap() + "</WavelengthData>\n".len();
        let block = &text[start..end];
        let u = block
            .replace(">Visible<", ">CIE-u<")
            .replace("0.25", "0.19")
            .replace("2.5e-1", "1.9e-1");
        let v = block
            .replace(">Visible<", ">CIE-v<")
            .replace("2.5e-1", "4.7e-1");
        let text = format!("<!-- before -->\n{}{u}{v}{}", &text[..end], &text[end..]);
        let x = read(&text, "colour.xml").unwrap();
        let bands: Vec<&str> = x.blocks().iter().map(|b| b.band.as_str()).collect();
        assert_eq!(bands, ["Visible", "CIE-u", "CIE-v"]);
        let (i, o) = (Angles::new(30.0, 0.0).dir(), Angles::new(40.0, 90.0).dir());
        assert!((x.eval(i, o) - 0.25).abs() < 1e-7);
        let again = read(&to_string(&x), "again.xml").unwrap();
        assert_eq!(again.blocks(), x.blocks());
    }

    /// `text` with the first ScatteringData value replaced by `with`.
    fn first_value(text: &str, with: &str) -> String {
        let start = text.find("<ScatteringData>").unwrap() + "<ScatteringData>\n".len();
        let end = start + text[start..].find('\t').unwrap();
        format!("{}{with}{}", &text[..start], &text[end..])
    }

    #[test]
    fn malformed_files_name_the_element_and_line() {
        let text = to_string(&small_klems());
        let cases: Vec<(String, &str)> = vec![
            (text[..text.len() / 2].to_string(), "not closed"),
            (first_value(&text, "NaN"), "not finite"),
            (
                text.replacen(">Columns<", ">Diagonal<", 1),
                "IncidentDataStructure",
            ),
            (
                text.replacen("Transmission Back", "Sideways", 1),
                "WavelengthDataDirection",
            ),
            (first_value(&text, "0.1x"), "not a number"),
        ];
        for (t, want) in cases {
            let e = match read(&t, "bad.xml") {
                Ok(_) => panic!("{want}: accepted"),
                Err(e) => e.to_string(),
            };
            assert!(e.contains(want), "{want}: {e}");
            assert!(e.starts_with("bad.xml:"), "{e}");
        }
        // One value too few.
        let first = text.find("<ScatteringData>").unwrap() + "<ScatteringData>".len();
        let mut t = text.clone();
        let cut = first + 2 + text[first + 2..].find('\t').unwrap();
        t.replace_range(first..cut + 1, "\n");
        let e = match read(&t, "short.xml") {
            Ok(_) => panic!("short file accepted"),
            Err(e) => e.to_string(),
        };
        assert!(e.contains("expected"), "{e}");
    }
}
