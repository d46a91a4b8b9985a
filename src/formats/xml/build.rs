//! Building new files: Klems and tensor-tree documents from components and [`Metadata`],
//! and changing a Klems file's layout or precision.

use super::dom::{self, Content};
use super::*;

impl XmlBsdf {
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

    pub(super) fn from_template(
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
}
