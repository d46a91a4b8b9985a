//! LBNL/WINDOW XML BSDF files: Klems matrices (`Columns`, `Rows`) and tensor trees
//! (`TensorTree3`, `TensorTree4`), read, evaluated and written exactly as RADIANCE's libBSDF
//! understands them.
//!
//! * `read.rs`: [`read()`] parses a file into an [`XmlBsdf`]: every `WavelengthData` block (Visible, Solar,
//!   CIE-X/Z, CIE-u/v ...) with its component and data, plus the whole document, so that
//!   elements goniod does not interpret (WINDOW6 thermal fields, material names, geometry)
//!   survive a read/write round trip. Reading is total: malformed input is an [`XmlError`]
//!   naming the element and line, never a panic.
//! * `build.rs`: [`XmlBsdf::new_klems`] and [`XmlBsdf::new_ttree`] make a new file from
//!   components and [`Metadata`]; `write.rs`: [`write()`] / [`to_string`] serialise one.
//! * `eval.rs`: `impl Bsdf for XmlBsdf` evaluates the photometric (Visible) blocks. With one transmission
//!   block only, the other direction is answered from it with the vectors swapped, as RADIANCE
//!   does.
//!
//! This file holds the types and accessors. Component names follow WINDOW's table (REFERENCE §2; [`Component::xml_direction`]).

mod build;
pub mod dom;
mod eval;
mod read;
mod write;

pub use read::read;
pub use write::{to_string, write, write_significant};

use crate::bsdf::geom::{Component, Dir, Hemisphere};
use crate::bsdf::klems::{KlemsBasis, KlemsMatrix, Ring};
use crate::bsdf::ttree::TensorTree;
use crate::bsdf::Bsdf;
use dom::Document;
use read::find_path;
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

impl XmlBsdf {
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

#[cfg(test)]
mod tests {
    use super::dom::Element;
    use super::write::scattering_text;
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
