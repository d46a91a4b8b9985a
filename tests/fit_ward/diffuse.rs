//! The Ward route on diffuse materials: a Lambertian and a matte surface with a weak sheen,
//! scanned along pgII-like paths, come back within 1% and 3% of the truth at measured and
//! unmeasured incidences, and every stage's own error is reported (zero for a Lambertian).

use goniod::bsdf::measured::IncidentSet;
use goniod::bsdf::ttree::Prune;
use goniod::bsdf::walter::{WalterModel, WalterParams};
use goniod::bsdf::{Angles, Bsdf, Component, Dir, Hemisphere, Side};
use goniod::fit::metrics;
use goniod::fit::ward::synth::{scan, ScanPlan};
use goniod::fit::ward::{fit, LeaveOneOut, WardOptions};
use goniod::formats::pabopto::{self, WriteHeader};
use goniod::formats::xml::Metadata;

const MEASURED: [f64; 6] = [0.0, 15.0, 30.0, 45.0, 60.0, 75.0];
const UNMEASURED: [f64; 5] = [7.5, 22.5, 37.5, 52.5, 67.5];

fn reflection() -> Component {
    Component::new(Side::Front, Hemisphere::Reflection)
}

/// A Walter material with the given diffuse weight and a weak, broad sheen `ksr`.
fn material(kd: f64, ksr: f64) -> WalterModel {
    WalterModel::both_sides(WalterParams {
        kd,
        ksr,
        f0r: 0.04,
        alpha_r: 0.35,
        kst: 0.0,
        eta_i: 1.0,
        eta_o: 1.5,
        f0t: 0.04,
        alpha_t: 0.3,
    })
}

/// pgII-like scans (rings 3 degrees apart, 0.5 degrees along them) at `MEASURED`.
fn scans(truth: &dyn Bsdf, noise: f64) -> Vec<IncidentSet> {
    MEASURED
        .iter()
        .enumerate()
        .map(|(k, &t)| {
            let plan = ScanPlan {
                step_deg: 0.5,
                noise,
                additive_noise: noise * 1e-2,
                seed: 7 + k as u64,
                ..ScanPlan::default()
            };
            scan(truth, Angles::new(t, 0.0).dir(), reflection(), &plan)
        })
        .collect()
}

fn dirs(thetas: &[f64], phi: f64) -> Vec<Dir> {
    thetas.iter().map(|&t| Angles::new(t, phi).dir()).collect()
}

/// rel_rms of the model and of its rank-3 -g 6 tree against the truth at measured and
/// unmeasured incidences.
fn scores(truth: &dyn Bsdf, sets: &[IncidentSet]) -> [f64; 4] {
    let (model, _) = fit(sets, &WardOptions::default()).unwrap();
    let tree = goniod::fit::export::tensor_tree_xml(
        &model,
        &goniod::fit::export::TreeSpec::cells(3, 6, Prune::Percentile(90.0)),
        &Metadata::default(),
    )
    .unwrap();
    let (m, u) = (dirs(&MEASURED, 0.0), dirs(&UNMEASURED, 90.0));
    let s = |b: &dyn Bsdf, d: &[Dir]| metrics::score(truth, b, d, 32).unwrap().rel_rms;
    [s(&model, &m), s(&model, &u), s(&tree, &m), s(&tree, &u)]
}

#[test]
fn a_lambertian_comes_back_within_one_percent() {
    let truth = material(0.75, 0.0);
    let s = scores(&truth, &scans(&truth, 0.0));
    assert!(
        s.iter().all(|&x| x <= 0.01),
        "rel_rms model meas/unmeas, tree meas/unmeas: {s:?}"
    );
}

#[test]
fn a_matte_surface_with_a_sheen_comes_back_within_three_percent() {
    let truth = material(0.75, 0.03);
    let s = scores(&truth, &scans(&truth, 0.01));
    assert!(
        s.iter().all(|&x| x <= 0.03),
        "rel_rms model meas/unmeas, tree meas/unmeas: {s:?}"
    );
}

#[test]
fn every_stage_of_a_lambertian_is_exact() {
    let truth = material(0.75, 0.0);
    let opts = WardOptions {
        leave_one_out: LeaveOneOut::Chains,
        ..WardOptions::default()
    };
    let (_, report) = fit(&scans(&truth, 0.0), &opts).unwrap();
    assert_eq!(report.per_incident.len(), MEASURED.len());
    for r in &report.per_incident {
        assert!(r.rel_rms < 1e-9 && r.log_rms < 1e-9, "lobe fit {r:?}");
        assert!(r.background_rel_rms < 1e-9, "background {r:?}");
        assert!(
            (r.diffuse - 0.75 / std::f64::consts::PI).abs() < 1e-12,
            "{r:?}"
        );
        let ends = r.theta < 1.0 || r.theta > 74.0;
        match r.interpolation {
            None => assert!(
                ends,
                "interior incidence without a leave-one-out error: {r:?}"
            ),
            Some(e) => {
                assert!(!ends, "{r:?}");
                assert!(e.rel_rms < 1e-9 && e.log_rms < 1e-9, "{r:?}");
            }
        }
    }
}

#[test]
fn stage_errors_point_at_the_stage_that_fails() {
    // A sheen over a Lambertian: the constant part no longer explains everything, so the
    // background carries something and its error is reported; leaving an incidence out
    // costs more than fitting it.
    let truth = material(0.5, 0.3);
    let opts = WardOptions {
        leave_one_out: LeaveOneOut::Chains,
        ..WardOptions::default()
    };
    let (_, report) = fit(&scans(&truth, 0.0), &opts).unwrap();
    assert!(report
        .per_incident
        .iter()
        .any(|r| r.interpolation.is_some()));
    for r in &report.per_incident {
        // The constant part is the BSDF's low end: the body plus the sheen's minimum.
        let body = 0.5 / std::f64::consts::PI;
        assert!(r.diffuse > body && r.diffuse < body + 0.01, "{r:?}");
        assert!(
            r.background_rel_rms > 0.0 && r.background_rel_rms < 0.05,
            "{r:?}"
        );
        if let Some(e) = r.interpolation {
            assert!(e.rel_rms >= r.rel_rms, "left out {e:?} vs fitted {r:?}");
        }
    }
}

#[test]
fn the_summary_reports_each_stage_and_the_tree_against_the_model() {
    let truth = material(0.75, 0.0);
    let dir = tempfile::tempdir().unwrap();
    let mut files = Vec::new();
    for (k, set) in scans(&truth, 0.0).iter().enumerate() {
        let path = dir.path().join(format!("lambertian_{k}.txt"));
        let mut f = std::fs::File::create(&path).unwrap();
        pabopto::write(set, &WriteHeader::default(), &mut f).unwrap();
        files.push(path);
    }
    let summary = dir.path().join("summary.json");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_goniod"))
        .args(["fit", "ward"])
        .args(&files)
        .arg("--out")
        .arg(dir.path().join("out.xml"))
        .arg("--summary")
        .arg(&summary)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let stages = &v["stages"];
    let tree = stages["tree_vs_model"]["rel_rms"].as_f64().unwrap();
    assert!(tree < 1e-6, "{stages}");
    let rows = stages["per_incident"].as_array().unwrap();
    assert_eq!(rows.len(), MEASURED.len());
    for r in rows {
        assert!(r["lobe_fit"]["rel_rms"].as_f64().unwrap() < 1e-6, "{r}");
        assert!(r["background_rel_rms"].as_f64().unwrap() < 1e-6, "{r}");
    }
    let loo = rows
        .iter()
        .filter(|r| !r["interpolation"].is_null())
        .count();
    assert_eq!(loo, MEASURED.len() - 2, "{stages}");
}
