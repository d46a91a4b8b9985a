//! Evaluation: `impl Bsdf for XmlBsdf` over the photometric (Visible) blocks.

use super::*;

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
