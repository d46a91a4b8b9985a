//! `goniod stability`: a quick end-to-end study writes a table, CSV, JSON and valid SVG charts;
//! the measured-files path runs too and bad input is a clear error.

use crate::common;

use goniod::bsdf::{Angles, Hemisphere};
use goniod::fit::walter::synth::{scan, ScanPlan};
use goniod::formats::material::preset;
use goniod::formats::pabopto::{write, WriteHeader};
use quick_xml::events::Event;
use quick_xml::Reader;
use std::path::Path;
use std::process::Command;

/// Parses an SVG completely; returns the root element's name and all text content.
fn parse_svg(path: &Path) -> (String, String) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut r = Reader::from_str(&text);
    let mut root = None;
    let mut texts = String::new();
    loop {
        match r.read_event() {
            Ok(Event::Start(e)) | Ok(Event::Empty(e)) => {
                if root.is_none() {
                    root = Some(String::from_utf8_lossy(e.name().as_ref()).to_string());
                }
            }
            Ok(Event::Text(t)) => {
                texts.push_str(&String::from_utf8_lossy(t.as_ref()));
                texts.push('\n');
            }
            Ok(Event::Eof) => break,
            Ok(_) => {}
            Err(e) => panic!(
                "{}: invalid XML at {}: {e}",
                path.display(),
                r.buffer_position()
            ),
        }
    }
    (root.unwrap_or_default(), texts)
}

#[test]
fn quick_material_study_writes_table_csv_json_and_svg() {
    let dir = common::tempdir();
    let out = dir.path().join("st");
    let o = Command::new(common::goniod_bin())
        .args([
            "stability",
            "--material",
            "frosted-glass",
            "--quick",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    // Charts: one per method and perturbation kind, valid SVG with labelled axes and legend.
    for m in ["walter", "ward"] {
        for k in ["noise", "incident", "decimate", "outliers", "blind"] {
            let p = out.join(format!("{m}-{k}.svg"));
            let (root, texts) = parse_svg(&p);
            assert_eq!(root, "svg", "{}", p.display());
            assert!(
                texts.contains("error vs reference"),
                "{}: no y label",
                p.display()
            );
            assert!(
                texts.contains("rel_rms median"),
                "{}: no legend",
                p.display()
            );
            assert!(texts.contains(m), "{}: no title", p.display());
        }
    }
    assert!(parse_svg(&out.join("walter-noise.svg"))
        .1
        .contains("relative noise sd (%)"));
    // The table: a row per method, kind and level (quick: 2 levels per kind).
    let md = std::fs::read_to_string(out.join("stability.md")).unwrap();
    for needle in [
        "## walter",
        "## ward",
        "| noise | 5% |",
        "| blind | 10 deg |",
        "alpha_t",
    ] {
        assert!(md.contains(needle), "stability.md lacks {needle:?}:\n{md}");
    }
    let rows = md
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| perturbation"))
        .count();
    assert_eq!(rows, 2 * 5 * 2, "{md}");
    // CSV: header and one line per quantity of every row; medians are numbers.
    let csv = std::fs::read_to_string(out.join("stability.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[0], "method");
    let body: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(body.len(), 5 * 2 * (10 + 7));
    assert!(body.iter().all(|r| r.len() == header.len()));
    // The Walter fit of a Walter material at 0 noise is close to the truth.
    let walter_rel = body
        .iter()
        .find(|r| r[0] == "walter" && r[1] == "noise" && r[2] == "0" && r[4] == "rel_rms")
        .unwrap();
    let v: f64 = walter_rel[6].parse().unwrap();
    assert!(v < 0.1, "Walter rel_rms at 0 noise: {v}");
    // JSON: every trial recorded, seeds 1..=3.
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("stability.json")).unwrap())
            .unwrap();
    assert_eq!(j["trials"].as_array().unwrap().len(), 2 * 10 * 3);
    assert_eq!(j["rows"].as_array().unwrap().len(), 20);
}

#[test]
fn measured_files_study_runs_against_the_refit() {
    let dir = common::tempdir();
    let truth = preset("diffuse-paper").unwrap();
    let plan = ScanPlan {
        incident: [0.0, 30.0, 60.0]
            .iter()
            .map(|&t| Angles::new(t, 0.0).dir())
            .collect(),
        hemispheres: vec![Hemisphere::Reflection],
        along_deg: 3.0,
        peak_patch: None,
        noise: 0.02,
        ..ScanPlan::default()
    };
    let mut files = Vec::new();
    for (k, s) in scan(&truth, &plan).sets.iter().enumerate() {
        let p = dir.path().join(format!("in{k}.txt"));
        let mut f = std::fs::File::create(&p).unwrap();
        write(s, &WriteHeader::default(), &mut f).unwrap();
        files.push(p);
    }
    let out = dir.path().join("st");
    let o = Command::new(common::goniod_bin())
        .args([
            "stability",
            "--quick",
            "--seeds",
            "2",
            "--methods",
            "walter",
            "--out",
        ])
        .arg(&out)
        .args(&files)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("stability.md")).unwrap();
    assert!(md.contains("refit of the unperturbed data"), "{md}");
    assert!(out.join("walter-outliers.svg").exists());
    assert!(!out.join("ward-noise.svg").exists());
}

#[test]
fn bad_input_is_a_clear_error() {
    let dir = common::tempdir();
    let run = |args: &[&str]| {
        Command::new(common::goniod_bin())
            .arg("stability")
            .args(args)
            .arg("--out")
            .arg(dir.path().join("x"))
            .output()
            .unwrap()
    };
    let o = run(&["--material", "velvet"]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("velvet"), "{e}");
    let o = run(&[]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--material"));
    let o = run(&["--material", "mirror", "--seeds", "0"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("--seeds"));
}

/// `goniod results` on one preset, quick: the page has the seed's three tables beside
/// goniod's numbers, and every chart it links exists.
#[test]
fn results_page_links_existing_charts() {
    let dir = common::tempdir();
    let docs = dir.path().join("docs");
    let o = Command::new(common::goniod_bin())
        .args(["results", "--materials", "mirror", "--quick", "--docs"])
        .arg(&docs)
        .arg("--work")
        .arg(dir.path().join("work"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(docs.join("results.md")).unwrap();
    for needle in [
        "## Storage per method",
        "## Time per method",
        "## Accuracy per method",
        "Hunter Douglas (seed) | 257 MB",
        "| mirror (goniod) |",
        "## Stability",
    ] {
        assert!(md.contains(needle), "results.md lacks {needle:?}:\n{md}");
    }
    assert!(!md.contains("**Missing:**"), "{md}");
    let mut links = 0;
    for part in md.split("](").skip(1) {
        let target = &part[..part.find(')').unwrap()];
        assert!(
            docs.join(target).is_file(),
            "results.md links missing {target}"
        );
        if target.ends_with(".svg") {
            parse_svg(&docs.join(target));
            links += 1;
        }
    }
    assert!(links >= 7, "{links} charts linked");
}
