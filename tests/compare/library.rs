//! `goniod::fit::compare` on simulated scans of the presets: held-out errors against truth
//! errors, and the chooser on constructed cases.

use goniod::bsdf::{Angles, Bsdf, Dir, Hemisphere};
use goniod::fit::compare::candidates::CandidateSpec;
use goniod::fit::compare::choose::{choose, Evaluated};
use goniod::fit::compare::scene::Scene;
use goniod::fit::compare::{compare, CompareOptions, CompareOutcome, Input, NoMeter};
use goniod::fit::walter::synth::{scan, ScanPlan};
use goniod::formats::material::preset;

/// A small pgII-like scan of `material`: 1% noise, coarse paths.
pub fn synthetic(
    material: &dyn Bsdf,
    thetas: &[f64],
    phis: &[f64],
) -> Vec<goniod::bsdf::measured::IncidentSet> {
    let incident: Vec<Dir> = thetas
        .iter()
        .flat_map(|&t| phis.iter().map(move |&p| Angles::new(t, p).dir()))
        .collect();
    let plan = ScanPlan {
        incident,
        hemispheres: vec![Hemisphere::Reflection, Hemisphere::Transmission],
        path_spacing_deg: 4.0,
        along_deg: 1.0,
        peak_patch: Some((4.0, 0.5)),
        noise: 0.01,
        seed: 3,
        ..ScanPlan::default()
    };
    scan(material, &plan).sets
}

fn run(material: &str, thetas: &[f64], phis: &[f64], cands: &str) -> CompareOutcome {
    let truth = preset(material).unwrap();
    let sets = synthetic(&truth, thetas, phis);
    let opts = CompareOptions {
        candidates: CandidateSpec::parse_list(cands).unwrap(),
        klems_strata: 2,
        grid: 12,
        ..CompareOptions::default()
    };
    let mut o = opts;
    o.walter.restarts = 2;
    let input = Input {
        sets: &sets,
        truth: Some((&truth, material.to_string())),
        material: Some(material.into()),
        stored_blob_bytes: None,
    };
    compare(
        &input,
        &o,
        &NoMeter,
        &goniod::fit::clock::NoClock,
        &|_, _| {},
    )
    .unwrap()
}

fn print(out: &CompareOutcome) {
    for c in &out.comparison.candidates {
        eprintln!(
            "{}: truth {:?} heldout {:?} ({:.1}s, {} bytes)",
            c.label, c.truth_error, c.heldout_error, c.seconds, c.bytes
        );
    }
}

fn evaluated(out: &CompareOutcome, only: &[&str]) -> Vec<Evaluated> {
    out.comparison
        .candidates
        .iter()
        .filter(|c| only.is_empty() || only.contains(&c.label.as_str()))
        .map(|c| Evaluated {
            label: c.label.clone(),
            bytes: c.bytes,
            error: c.truth_error.unwrap(),
        })
        .collect()
}

fn assert_heldout_agrees(out: &CompareOutcome) {
    for c in &out.comparison.candidates {
        let (tr, ho) = (
            c.truth_error.unwrap().rel_rms,
            c.heldout_error.unwrap().rel_rms,
        );
        assert!(
            ho <= 2.0 * tr && tr <= 2.0 * ho,
            "{}: held-out rel_rms {ho:.4} vs truth {tr:.4}",
            c.label
        );
    }
}

fn scene(text: &str) -> Scene {
    Scene::parse(text, "test scene").unwrap()
}

/// The anisotropic redirecting film: the Walter model cannot bend the beam, a rank-4 tree can.
/// Held-out errors of the Walter model and both trees agree with their truth errors.
#[test]
fn film_walter_fails_a_tree_is_chosen_and_heldout_matches_truth() {
    let out = run(
        "redirecting-film",
        &[0.0, 30.0, 60.0],
        &[0.0, 90.0, 180.0, 270.0],
        "walter-params,ward-tt3-g4,ward-tt4-g4",
    );
    print(&out);
    assert_heldout_agrees(&out);
    let ch = choose(&scene("max_log_rms = 0.5\n"), &evaluated(&out, &[]));
    let walter = ch.rows.iter().find(|r| r.label == "walter-params").unwrap();
    assert!(!walter.pass, "{ch:?}");
    assert!(walter.checks[0].margin < 0.0);
    assert_eq!(ch.chosen.as_deref(), Some("ward-tt4-g4"), "{ch:?}");
}

/// Frosted glass is a Walter material: its parameters pass and, being smallest, are chosen.
/// Among trees a loose requirement picks a smaller tree than a strict one; an impossible one
/// names the requirement and the margin.
#[test]
fn frosted_glass_walter_chosen_loose_smaller_than_strict_impossible_explained() {
    let out = run(
        "frosted-glass",
        &[0.0, 15.0, 30.0, 45.0, 60.0],
        &[0.0],
        "walter-params,ward-tt3-g4,ward-tt3-g5",
    );
    print(&out);
    let all = evaluated(&out, &[]);
    let ch = choose(&scene("max_rel_rms = 0.05\nmax_log_rms = 0.05\n"), &all);
    assert_eq!(ch.chosen.as_deref(), Some("walter-params"), "{ch:?}");
    assert!(
        ch.rows
            .iter()
            .find(|r| r.label == "walter-params")
            .unwrap()
            .pass
    );

    let trees = evaluated(&out, &["ward-tt3-g4", "ward-tt3-g5"]);
    let loose = choose(&scene("max_rel_rms = 0.8\n"), &trees);
    let strict = choose(&scene("max_rel_rms = 0.45\n"), &trees);
    let bytes = |l: &Option<String>| {
        trees
            .iter()
            .find(|e| Some(&e.label) == l.as_ref())
            .unwrap()
            .bytes
    };
    assert_eq!(loose.chosen.as_deref(), Some("ward-tt3-g4"), "{loose:?}");
    assert_eq!(strict.chosen.as_deref(), Some("ward-tt3-g5"), "{strict:?}");
    assert!(bytes(&loose.chosen) < bytes(&strict.chosen));

    let none = choose(&scene("max_rel_rms = 1e-6\nmax_bytes = 100000000\n"), &all);
    assert!(none.chosen.is_none());
    let f = none.failure.unwrap();
    assert_eq!(f.key, "max_rel_rms");
    assert_eq!(f.candidate, "walter-params");
    assert!(f.excess > 0.0 && f.ratio > 1.0);
    let s = f.sentence();
    assert!(
        s.contains("max_rel_rms") && s.contains("walter-params"),
        "{s}"
    );

    // Trees' held-out errors agree with truth here too (the Walter model is exact on its own
    // material, so its held-out error is the 1% noise: see the film test for the Walter check).
    for c in &out.comparison.candidates[1..] {
        let (tr, ho) = (
            c.truth_error.unwrap().rel_rms,
            c.heldout_error.unwrap().rel_rms,
        );
        assert!(
            ho <= 2.0 * tr && tr <= 2.0 * ho,
            "{}: {ho} vs {tr}",
            c.label
        );
    }
    let w = &out.comparison.candidates[0];
    assert!(w.heldout_error.unwrap().rel_rms < 0.03, "{w:?}");
}
