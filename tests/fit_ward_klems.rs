//! Klems matrices written by `fit::ward::klems_out` (the writer every Ward and comparison
//! Klems goes through): RADIANCE loads them and evaluates them like goniod, and at 4
//! significant digits the data text is never longer than RADIANCE's own `bsdf2klems` layout
//! (one `\t%.3e\n` per value) for the same matrix.

mod common;
#[allow(dead_code)]
mod interop_xml_support;

use goniod::bsdf::klems::KlemsBasis;
use goniod::bsdf::Bsdf;
use goniod::fit::ward::klems_out::klems_xml_on;
use goniod::formats::xml::{self, BlockData, Metadata};
use interop_xml_support::*;

/// `v` as C's `%.3e`.
fn c_e3(v: f64) -> String {
    let r = format!("{v:.3e}");
    let (m, e) = r.split_once('e').unwrap();
    let e: i32 = e.parse().unwrap();
    format!("{m}e{}{:02}", if e < 0 { '-' } else { '+' }, e.abs())
}

/// The text of every `ScatteringData` element, in order.
fn data_texts(doc: &str) -> Vec<&str> {
    doc.split("<ScatteringData>")
        .skip(1)
        .map(|s| &s[..s.find("</ScatteringData>").unwrap()])
        .collect()
}

#[test]
fn written_klems_is_no_larger_than_radiance_and_loads_in_radiance() {
    let Some(rad) =
        common::radiance("written_klems_is_no_larger_than_radiance_and_loads_in_radiance")
    else {
        return;
    };
    let tmp = common::tempdir();
    let w = walter();
    for (k, basis) in [KlemsBasis::full(), KlemsBasis::half()]
        .into_iter()
        .enumerate()
    {
        let doc = klems_xml_on(&w, &basis, 2, 2, &Metadata::default()).unwrap();
        assert_eq!(doc.blocks().len(), 4);
        let text = xml::to_string(&doc);
        // Size: each block's data text against RADIANCE's layout of the same values.
        let texts = data_texts(&text);
        assert_eq!(texts.len(), doc.blocks().len());
        for (t, b) in texts.iter().zip(doc.blocks()) {
            let BlockData::Klems(m) = &b.data else {
                panic!("not Klems")
            };
            let radiance: usize = m.values().iter().map(|&v| c_e3(v).len() + 2).sum();
            assert!(
                t.len() <= radiance,
                "{} {}: {} bytes vs RADIANCE's {radiance}",
                basis.name(),
                b.component,
                t.len()
            );
        }
        // Round trip: every value within half a unit of its 4th significant digit.
        let back = xml::read(&text, "klems.xml").unwrap();
        for (a, b) in doc.blocks().iter().zip(back.blocks()) {
            let (BlockData::Klems(ma), BlockData::Klems(mb)) = (&a.data, &b.data) else {
                panic!("not Klems")
            };
            for (p, q) in ma.values().iter().zip(mb.values()) {
                assert!((p - q).abs() <= 5e-4 * p.abs(), "{p} read back as {q}");
            }
        }
        // RADIANCE against goniod's unrounded matrix (rounding and RADIANCE's perturbation
        // together stay inside 1e-3) and against goniod's reading of the file.
        let path = tmp.path().join(format!("klems-{k}.xml"));
        std::fs::write(&path, &text).unwrap();
        check_against_radiance(&rad, &path, &doc, 40 + k as u64, tmp.path());
        check_against_radiance(&rad, &path, &back, 50 + k as u64, tmp.path());
        let report = check_bsdf_accepts(&rad, &path);
        // checkBSDF names Klems Full ("Klems_Full"); other bases are an "Unknown_Matrix".
        assert!(
            report.contains("Klems") || report.contains("_Matrix"),
            "{report}"
        );
        // The matrix is the model's: hemispherical transmittance at normal incidence within
        // a few percent of the model's own (Klems Half is coarse for a glossy lobe).
        let n = goniod::bsdf::Angles::new(0.0, 0.0).dir();
        let (hm, hk) = (
            w.hemispherical(n, goniod::bsdf::Hemisphere::Transmission),
            back.hemispherical(n, goniod::bsdf::Hemisphere::Transmission),
        );
        assert!(
            (hk / hm - 1.0).abs() < 0.05,
            "{}: {hk} vs {hm}",
            basis.name()
        );
    }
}
