//! `goniod compare` on noisy real-like raw exports (detector floor, negative values, grazing
//! noise above the real peak after the division by cos theta): the held-out error ranks the
//! models. For a glossy paper with one GGX lobe the Walter fit comes first, at the
//! measurement's own noise level, which is reported beside each figure; for a two-lobe paper
//! Walter cannot represent, a Ward candidate should come first. The Walter fit of such data,
//! weighted by the estimated noise model, lands closer to the true parameters than unweighted.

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
    exports_with(dir, material, seed, &noisy())
}

fn exports_with(
    dir: &Path,
    material: &dyn goniod::bsdf::Bsdf,
    seed: u64,
    sampling: &Sampling,
) -> (Vec<PathBuf>, f64) {
    let mut files = Vec::new();
    let mut grazing: f64 = 0.0;
    for (k, theta) in [15.0, 35.0, 55.0].iter().enumerate() {
        let w = write_raw(
            dir,
            &format!("in{theta}.txt"),
            material,
            *theta,
            sampling,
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
fn compare(dir: &Path, files: &[PathBuf], candidates: &str) -> (Vec<(String, f64)>, Value, String) {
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
        candidates,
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
    let (rows, json, md) = compare(dir.path(), &files, "walter-params,ward-tt3-g6");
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

/// A two-lobe paper (no Walter parameter set represents it) on noisy, ring-sampled raw
/// exports: the best Ward candidate's held-out error is below the Walter fit's. Measured:
/// Walter 0.159, ward-tt3-g6 0.170, ward-tt3-g8 0.150, noise level 0.085 (the Ward route's
/// constant part and refitted background heights brought its lobe fit below Walter's
/// mismatch; before them the best Ward candidate scored 0.23).
#[test]
fn a_material_walter_cannot_represent_ranks_a_ward_candidate_first() {
    let dir = tempfile::tempdir().unwrap();
    let (files, grazing) = exports(dir.path(), &two_lobe_paper(), 200);
    let (rows, json, _) = compare(dir.path(), &files, "walter-params,ward-tt3-g6,ward-tt3-g8");
    report("two-lobe paper", &rows, &json, grazing);
    assert!(
        grazing > 1.0,
        "grazing noise exceeds the real peak: {grazing}"
    );
    let walter = rows.iter().find(|r| r.0 == "walter-params").unwrap().1;
    let ward = rows
        .iter()
        .filter(|r| r.0.starts_with("ward-"))
        .map(|r| r.1)
        .fold(f64::INFINITY, f64::min);
    assert!(ward < walter, "best Ward candidate {ward}, Walter {walter}");
}

/// The Walter fit of noisy raw exports with and without the noise weighting (detector floor
/// and relative term estimated from the data): weighted, the parameters are closer to the
/// truth, because the near-horizon samples whose floor noise is divided by cos theta no
/// longer pull the fit.
#[test]
fn noise_weighting_brings_the_walter_fit_closer_to_the_truth() {
    use goniod::fit::walter::{fit_weighted, weights_for, FitOptions, NoiseWeighting};
    use goniod::formats::pabopto::calibration::{calibrate, Calibration, InputPolicy};
    use goniod::formats::pabopto::{RawHandling, ReadOptions};
    let truth = walter_paper().front.unwrap();
    let err = |p: &goniod::bsdf::walter::WalterParams| {
        [
            (p.kd, truth.kd),
            (p.ksr, truth.ksr),
            (p.alpha_r, truth.alpha_r),
            (p.f0r, truth.f0r),
        ]
        .iter()
        .map(|(a, b)| ((a - b) / b).powi(2))
        .sum::<f64>()
        .sqrt()
    };
    let cal = Calibration::beam(BEAM_UA, APERTURE_SR).unwrap();
    let opts = ReadOptions {
        flip: false,
        raw: RawHandling::Uncalibrated,
    };
    // A noisier detector than `noisy`: a floor of a fifth of the diffuse signal at the normal.
    let sampling = Sampling {
        floor_ua: 6e-3,
        ..noisy()
    };
    let mut lines = Vec::new();
    for seed in [300, 310, 320, 330] {
        let dir = tempfile::tempdir().unwrap();
        let (files, grazing) = exports_with(dir.path(), &walter_paper(), seed, &sampling);
        let sets: Vec<_> = goniod::store::pabopto_io::read_files(&files, &opts)
            .unwrap()
            .into_iter()
            .map(|mut r| {
                calibrate(&mut r.data, &r.name, Some(&cal), &InputPolicy::default()).unwrap();
                r.data.set
            })
            .collect();
        let w = weights_for(&sets).unwrap();
        let base = FitOptions {
            restarts: 2,
            ..FitOptions::default()
        };
        let plain = fit_weighted(&sets, &w, &base).unwrap();
        let weighted = fit_weighted(
            &sets,
            &w,
            &FitOptions {
                noise: NoiseWeighting::Model {
                    floor: None,
                    relative: None,
                },
                ..base
            },
        )
        .unwrap();
        let (a, b) = (
            err(plain.front.as_ref().unwrap()),
            err(weighted.front.as_ref().unwrap()),
        );
        lines.push(format!(
            "seed {seed} (grazing noise {grazing:.1} x the peak): parameter error unweighted \
             {a:.4}, noise-weighted {b:.4} ({:?} / {:?})",
            plain.front.unwrap(),
            weighted.front.unwrap()
        ));
        println!("{}", lines.last().unwrap());
        assert!(b < a, "{}", lines.join("\n"));
    }
}
