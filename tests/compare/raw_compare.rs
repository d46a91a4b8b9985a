//! `goniod compare` on noisy real-like raw exports (detector floor, negative values, grazing
//! noise above the real peak after the division by cos theta): the held-out error ranks the
//! models. For a glossy paper with one GGX lobe the Walter fit comes first, at the
//! measurement's own noise level, which is reported beside each figure.

use crate::raw_support;

use raw_support::*;
use serde_json::Value;
use std::path::{Path, PathBuf};

fn noisy() -> Sampling {
    Sampling {
        ring_deg: 2.0,
        along_deg: 0.5,
        max_theta: 89.95,
        peak_patch: Some((5.0, 0.25)),
        floor_ua: 1.5e-3,
        relative: 0.02,
    }
}

/// Writes three incidences of `material`; returns the files and the largest grazing/peak.
fn exports(dir: &Path, material: &dyn goniod::bsdf::Bsdf, seed: u64) -> (Vec<PathBuf>, f64) {
    let mut files = Vec::new();
    let mut grazing: f64 = 0.0;
    for (k, theta) in [15.0, 35.0, 55.0].iter().enumerate() {
        let w = write_raw(
            dir,
            &format!("in{theta}.txt"),
            material,
            *theta,
            &noisy(),
            seed + k as u64,
            None,
        );
        assert!(w.negative > 0);
        grazing = grazing.max(w.grazing_over_peak);
        files.push(w.path);
    }
    (files, grazing)
}

/// Runs compare and returns (label, held-out rel_rms) per candidate, and the report.
fn compare(dir: &Path, files: &[PathBuf]) -> (Vec<(String, f64)>, Value, String) {
    let out = dir.join("cmp");
    let beam = BEAM_UA.to_string();
    let ap = APERTURE_SR.to_string();
    let mut args: Vec<&str> = vec!["compare"];
    args.extend(files.iter().map(|f| f.to_str().unwrap()));
    args.extend([
        "--beam-signal",
        &beam,
        "--aperture-sr",
        &ap,
        "--quick",
        "--candidates",
        "walter-params,ward-tt3-g6",
        "--out",
        out.to_str().unwrap(),
    ]);
    ok(&args);
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("candidates.json")).unwrap())
            .unwrap();
    let md = std::fs::read_to_string(out.join("candidates.md")).unwrap();
    let rows = json["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            println!(
                "    {}: samples {} directions {}",
                c["label"],
                c["heldout_samples_error"]["rel_rms"],
                c["heldout_directions_error"]["rel_rms"]
            );
            (
                c["label"].as_str().unwrap().to_string(),
                c["heldout_error"]["rel_rms"].as_f64().unwrap(),
            )
        })
        .collect();
    (rows, json, md)
}

fn report(name: &str, rows: &[(String, f64)], json: &Value, grazing: f64) {
    let h = &json["heldout"];
    println!(
        "{name}: grazing noise / peak {grazing:.1}; left out beyond {} deg: {} samples; noise \
         level rel_rms {} log_rms {}",
        h["max_theta_out"], h["beyond_limit"], h["noise"]["rel_rms"], h["noise"]["log_rms"]
    );
    for (l, e) in rows {
        println!("  {l}: held-out rel_rms {e:.4}");
    }
}

#[test]
fn walter_material_ranks_the_walter_fit_first() {
    let dir = tempfile::tempdir().unwrap();
    let (files, grazing) = exports(dir.path(), &walter_paper(), 100);
    let (rows, json, md) = compare(dir.path(), &files);
    report("Walter paper", &rows, &json, grazing);
    assert!(
        grazing > 1.0,
        "grazing noise exceeds the real peak: {grazing}"
    );
    let walter = rows.iter().find(|r| r.0 == "walter-params").unwrap().1;
    let ward = rows.iter().find(|r| r.0 == "ward-tt3-g6").unwrap().1;
    assert!(walter < ward, "walter {walter} ward {ward}");
    // Reported: the limit, what it left out, and the noise level beside each figure.
    assert!(json["heldout"]["beyond_limit"].as_u64().unwrap() > 0);
    assert!(json["heldout"]["noise"]["rel_rms"].as_f64().unwrap() > 0.0);
    assert!(md.contains("outgoing theta above 85 degrees"), "{md}");
    assert!(md.contains("| `walter-params` |"), "{md}");
}
