//! LBNL XML interop with RADIANCE: every shipped file loads and evaluates as in
//! `pyradiance.bsdf` (query Y and direct_hemi, both sides); files goniod writes (Klems and
//! tensor trees) load in RADIANCE, evaluate there to goniod's values, and pass `checkBSDF`;
//! read/write round trips keep every element outside `ScatteringData`.

use crate::common;
use crate::interop_xml_support;

use goniod::bsdf::klems::{KlemsBasis, KlemsMatrix};
use goniod::bsdf::ttree::{Prune, TensorTree, TreeOptions};
use goniod::bsdf::{Bsdf, Component, Hemisphere, Side};
use goniod::formats::xml::{self, dom, BlockData, Metadata, XmlBsdf};
use interop_xml_support::*;
use std::path::Path;

fn shipped_files(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "xml"))
        .collect();
    v.sort();
    v
}

#[test]
fn shipped_files_load_and_match_radiance() {
    let Some(dir) = common::shared_xml("shipped_files_load_and_match_radiance") else {
        return;
    };
    let files = shipped_files(&dir);
    assert!(
        files.len() >= 4,
        "expected the shipped XML files in {}",
        dir.display()
    );
    let rad = common::radiance("shipped_files_load_and_match_radiance");
    for (k, path) in files.iter().enumerate() {
        let text = std::fs::read_to_string(path).unwrap();
        let model = xml::read(&text, &path.display().to_string()).unwrap_or_else(|e| panic!("{e}"));
        assert!(!model.components().is_empty());
        if let Some(rad) = &rad {
            let tmp = common::tempdir();
            check_against_radiance(rad, path, &model, 1000 + k as u64, tmp.path());
        }
    }
}

#[test]
fn window6_file_keeps_bands_and_thermal_fields() {
    let Some(dir) = common::shared_xml("window6_file_keeps_bands_and_thermal_fields") else {
        return;
    };
    let path = dir.join("fabric-window6-klems.xml");
    let text = std::fs::read_to_string(&path).unwrap();
    let model = xml::read(&text, "fabric-window6-klems.xml").unwrap();
    assert_eq!(model.blocks().len(), 8);
    assert_eq!(
        model.blocks().iter().filter(|b| b.band == "Solar").count(),
        4
    );
    assert_eq!(
        model.material_field("ThermalConductivity").as_deref(),
        Some("0.15")
    );
    assert_eq!(
        model.material_field("Manufacturer").as_deref(),
        Some("Nysan")
    );
    // Round trip: every element outside ScatteringData survives, and the data too.
    let again = xml::read(&xml::to_string(&model), "rewritten").unwrap();
    let skip = |e: &dom::Element| e.local_name() == "ScatteringData";
    assert_eq!(
        dom::canonical(&model.document().root, &skip),
        dom::canonical(&again.document().root, &skip)
    );
    for (a, b) in model.blocks().iter().zip(again.blocks()) {
        let (BlockData::Klems(ma), BlockData::Klems(mb)) = (&a.data, &b.data) else {
            panic!()
        };
        for (x, y) in ma.values().iter().zip(mb.values()) {
            assert!((x - y).abs() <= 1e-7 * x.abs(), "{x} {y}");
        }
    }
}

#[test]
fn every_shipped_file_round_trips_as_canonical_xml() {
    let Some(dir) = common::shared_xml("every_shipped_file_round_trips_as_canonical_xml") else {
        return;
    };
    for path in shipped_files(&dir) {
        let text = std::fs::read_to_string(&path).unwrap();
        let a = xml::read(&text, "a").unwrap();
        let b = xml::read(&xml::to_string(&a), "b").unwrap();
        let skip = |e: &dom::Element| e.local_name() == "ScatteringData";
        assert_eq!(
            dom::canonical(&a.document().root, &skip),
            dom::canonical(&b.document().root, &skip),
            "{}",
            path.display()
        );
        assert_eq!(a.blocks().len(), b.blocks().len());
        for (x, y) in a.blocks().iter().zip(b.blocks()) {
            if let (BlockData::Tree(tx), BlockData::Tree(ty)) = (&x.data, &y.data) {
                assert_eq!(tx, ty, "{}", path.display());
            }
        }
    }
}

#[test]
fn written_klems_loads_in_radiance_with_the_same_values() {
    let Some(rad) = common::radiance("written_klems_loads_in_radiance_with_the_same_values") else {
        return;
    };
    let w = walter();
    let basis = KlemsBasis::full();
    let meta = Metadata {
        name: "goniod Walter test".into(),
        manufacturer: "goniod".into(),
        thickness_mm: Some(1.5),
        ..Default::default()
    };
    let tmp = common::tempdir();
    // All four blocks; then front-source blocks only, so that RADIANCE and goniod both answer
    // back-source transmission from the front block by reciprocity.
    let front_only = [
        Component::new(Side::Front, Hemisphere::Reflection),
        Component::new(Side::Front, Hemisphere::Transmission),
    ];
    for (k, set) in [Component::ALL.as_slice(), front_only.as_slice()]
        .into_iter()
        .enumerate()
    {
        let comps: Vec<(Component, KlemsMatrix)> = set
            .iter()
            // Anisotropic in the outgoing azimuth, so that a reversed lookup would show.
            .map(|&c| {
                let f =
                    |i: goniod::bsdf::Dir, o: goniod::bsdf::Dir| w.eval(i, o) * (1.0 + 0.5 * o.x());
                (c, KlemsMatrix::from_fn(&basis, c, f))
            })
            .collect();
        let x = XmlBsdf::new_klems(&meta, comps).unwrap();
        let path = tmp.path().join(format!("walter-klems-{k}.xml"));
        std::fs::write(&path, xml::to_string(&x)).unwrap();
        let back = xml::read(&std::fs::read_to_string(&path).unwrap(), "walter-klems.xml").unwrap();
        check_against_radiance(&rad, &path, &back, 7 + k as u64, tmp.path());
        let report = check_bsdf_accepts(&rad, &path);
        assert!(report.contains("Klems"), "{report}");
    }
}

#[test]
fn written_trees_load_in_radiance_with_the_same_values() {
    let Some(rad) = common::radiance("written_trees_load_in_radiance_with_the_same_values") else {
        return;
    };
    let w = walter();
    let tmp = common::tempdir();
    for rank in [3usize, 4] {
        let opts = TreeOptions {
            log2_res: if rank == 3 { 5 } else { 4 },
            supersample: true,
            prune: Prune::Percentile(90.0),
        };
        // Front source only for rank 4 keeps the test quick; rank 3 gets all four.
        let comps: Vec<Component> = if rank == 3 {
            Component::ALL.to_vec()
        } else {
            vec![
                Component::new(Side::Front, Hemisphere::Reflection),
                Component::new(Side::Front, Hemisphere::Transmission),
            ]
        };
        let trees: Vec<(Component, TensorTree)> = comps
            .into_iter()
            .map(|c| {
                let t = if rank == 3 {
                    TensorTree::from_fn_rank3(c, &opts, |i, o| w.eval(i, o))
                } else {
                    TensorTree::from_fn_rank4(c, &opts, |i, o| w.eval(i, o))
                };
                (c, t.unwrap())
            })
            .collect();
        let x = XmlBsdf::new_ttree(&Metadata::default(), trees).unwrap();
        let path = tmp.path().join(format!("walter-t{rank}.xml"));
        std::fs::write(&path, xml::to_string(&x)).unwrap();
        let back = xml::read(&std::fs::read_to_string(&path).unwrap(), "t").unwrap();
        assert_eq!(
            back.blocks(),
            x.blocks(),
            "rank {rank}: write/read changed the trees"
        );
        check_against_radiance(&rad, &path, &back, 11 + rank as u64, tmp.path());
        let report = check_bsdf_accepts(&rad, &path);
        assert!(report.contains("Tensor_Tree"), "{report}");
    }
}

#[test]
fn health_report_matches_checkbsdf_on_sawtooth() {
    // RADIANCE's own checkBSDF report for this file (sawtooth-checkBSDF.txt): interior
    // reflection Max. Tot. Dir 69.9%; reciprocity error min 0.0, avg 5.6, max 99.4 %.
    let Some(dir) = common::shared_xml("health_report_matches_checkbsdf_on_sawtooth") else {
        return;
    };
    let reference = std::fs::read_to_string(dir.join("sawtooth-checkBSDF.txt")).unwrap();
    assert!(reference.contains("69.9%") && reference.contains("5.6"));
    let text = std::fs::read_to_string(dir.join("sawtooth-klems.xml")).unwrap();
    let model = xml::read(&text, "sawtooth-klems.xml").unwrap();
    let report = goniod::bsdf::health::health(&model);
    let rf = report
        .components
        .iter()
        .find(|c| c.component == Component::new(Side::Front, Hemisphere::Reflection))
        .unwrap();
    assert!((rf.max - 0.699).abs() < 0.0006, "{report}");
    let r = report.reflection_front.unwrap();
    assert!(r.min_pct < 0.05, "{report}");
    assert!((r.avg_pct - 5.6).abs() < 0.5, "{report}");
    assert!(r.max_pct > 95.0 && r.max_pct <= 100.0, "{report}");
    // No back-side data: no back reflection pairs.
    assert!(report.reflection_back.is_none(), "{report}");
    println!("{report}");
}

/// Directions just either side of every Klems Full ring edge and phi boundary (including the
/// wrap of patch 0 at ±180/n), on both hemispheres. The offset, 1e-4 degrees, is above the
/// single-precision rounding of the vectors on RADIANCE's side (~4e-6 degrees) and far below
/// any patch size.
fn klems_edge_directions() -> Vec<goniod::bsdf::Angles> {
    use goniod::bsdf::Angles;
    let basis = KlemsBasis::full();
    let eps = 1e-4;
    let mut v = Vec::new();
    for (k, r) in basis.rings().iter().enumerate() {
        let mid = 0.5 * (r.theta_min + r.theta_max);
        if k > 0 {
            for p in [0.0, 7.0, 95.0, 181.0, 271.0] {
                v.push(Angles::new(r.theta_min - eps, p));
                v.push(Angles::new(r.theta_min + eps, p));
            }
        }
        for j in 0..r.n_phi {
            let edge = 360.0 * (j as f64 + 0.5) / r.n_phi as f64;
            v.push(Angles::new(mid, edge - eps));
            v.push(Angles::new(mid, edge + eps));
        }
        v.push(Angles::new(mid, 360.0 - eps));
        v.push(Angles::new(mid, eps));
    }
    let back: Vec<Angles> = v
        .iter()
        .map(|a| Angles::new(180.0 - a.theta, a.phi))
        .collect();
    v.extend(back);
    v
}

#[test]
fn klems_patch_lookup_agrees_with_radiance_at_edges() {
    let Some(rad) = common::radiance("klems_patch_lookup_agrees_with_radiance_at_edges") else {
        return;
    };
    use goniod::bsdf::Angles;
    let basis = KlemsBasis::full();
    let n = basis.len();
    let tmp = common::tempdir();
    // File A: the value names the outgoing patch; file B: the incident patch. Neighbouring
    // patches differ by 1%, far above RADIANCE's 3e-4 perturbation.
    for (label, by_outgoing) in [("outgoing", true), ("incident", false)] {
        let comps: Vec<(Component, KlemsMatrix)> = Component::ALL
            .into_iter()
            .map(|c| {
                let mut vals = vec![0.0; n * n];
                for o in 0..n {
                    for i in 0..n {
                        vals[o * n + i] = 1.01f64.powi(if by_outgoing { o } else { i } as i32);
                    }
                }
                (
                    c,
                    KlemsMatrix::new(basis.clone(), basis.clone(), vals).unwrap(),
                )
            })
            .collect();
        let x = XmlBsdf::new_klems(&Metadata::default(), comps).unwrap();
        let path = tmp.path().join(format!("edges-{label}.xml"));
        std::fs::write(&path, xml::to_string(&x)).unwrap();
        let fixed = [Angles::new(33.0, 17.0), Angles::new(147.0, 211.0)];
        let mut queries = Vec::new();
        for e in klems_edge_directions() {
            for f in fixed {
                queries.push(if by_outgoing {
                    Query::Eval(f, e)
                } else {
                    Query::Eval(e, f)
                });
            }
        }
        let values = radiance_values(&rad, &path, &queries, tmp.path());
        let bad = compare(&x, &queries, &values, REL, 0.0);
        assert!(
            bad.is_empty(),
            "{label} lookup: {} of {} edge queries disagree:\n{}",
            bad.len(),
            queries.len(),
            bad.iter().take(10).cloned().collect::<Vec<_>>().join("\n")
        );
    }
}

#[test]
fn rows_layout_and_mixed_bases_agree_with_radiance() {
    // Incident patches on Klems Half (the column basis), outgoing on Klems Full (the row
    // basis), written as Rows: RADIANCE must read the same values goniod evaluates.
    let Some(rad) = common::radiance("rows_layout_and_mixed_bases_agree_with_radiance") else {
        return;
    };
    let w = walter();
    let (ib, ob) = (KlemsBasis::half(), KlemsBasis::full());
    let comps: Vec<(Component, KlemsMatrix)> = Component::ALL
        .into_iter()
        .map(|c| {
            let mut vals = vec![0.0; ib.len() * ob.len()];
            for o in 0..ob.len() {
                for i in 0..ib.len() {
                    let v = w.eval(
                        ib.incident_centre(i, c.source),
                        ob.outgoing_centre(o, c.detector()),
                    );
                    vals[o * ib.len() + i] = v + 0.01 * (1.0 + (i % 7) as f64);
                }
            }
            (c, KlemsMatrix::new(ib.clone(), ob.clone(), vals).unwrap())
        })
        .collect();
    let mut x = XmlBsdf::new_klems(&Metadata::default(), comps).unwrap();
    x.set_klems_layout(xml::Structure::Rows).unwrap();
    let text = xml::to_string(&x);
    assert!(text.contains(">Rows<"));
    let tmp = common::tempdir();
    let path = tmp.path().join("rows.xml");
    std::fs::write(&path, &text).unwrap();
    let back = xml::read(&text, "rows.xml").unwrap();
    check_against_radiance(&rad, &path, &back, 77, tmp.path());
}
