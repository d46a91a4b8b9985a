//! The compressed objectives of the Walter fit (`--objective log` and `--objective cbrt`,
//! issue 6): recovery on a noisy scan with a high dynamic range, determinism for a seed, the
//! metric name in PARAMS.json, and the reason they exist: with multiplicative detector noise
//! and a peak several decades above the diffuse floor, Ngan's L2 is dominated by the peak's
//! absolute noise and gets the floor wrong, while a compressed objective gets it right
//! (measured by the truth metric `log_rms`, which looks at low values).

use crate::common;
use crate::fit_walter_support;

use fit_walter_support::*;
use goniod::bsdf::walter::{WalterModel, WalterParams};
use goniod::fit::metrics::{score, Scores};
use goniod::fit::walter::{fit_weighted, FitOptions, Objective, WalterFit};
use goniod::formats::pabopto::{write, WriteFormat, WriteHeader};
use std::process::Command;

/// Smooth glass over a faint diffuse body: reflection and transmission peaks of hundreds of
/// 1/sr over a floor of kd/π ≈ 0.005/sr, about five decades.
fn truth() -> WalterParams {
    params(0.015, 1.0, 0.04, 0.04, 0.9, 1.5, 0.06)
}

fn incident() -> Vec<goniod::bsdf::Dir> {
    front(&[0.0, 20.0, 40.0, 60.0])
}

/// A scan with 3% multiplicative noise (the pgII's accuracy, REFERENCE §6).
fn noisy_scan(seed: u64) -> goniod::fit::walter::synth::SynthScan {
    synth(&truth(), &plan(incident(), 1.5, 0.03, seed))
}

fn run(objective: Objective, seed: u64) -> (WalterFit, Scores) {
    let s = noisy_scan(41);
    let opts = FitOptions {
        objective,
        seed,
        ..FitOptions::default()
    };
    let fit = fit_weighted(&s.sets, &s.weights, &opts).unwrap();
    let sc = score(
        &WalterModel::both_sides(truth()),
        &fit.model(),
        &incident(),
        32,
    )
    .unwrap();
    let p = fit.front.expect("front parameters");
    eprintln!(
        "{objective}: rel_rms {:.4} log_rms {:.4}, kd {:.5} (truth {}), {:.2} s, converged {}, \
         warnings {:?}\n  {p:?}",
        sc.rel_rms,
        sc.log_rms,
        p.kd,
        truth().kd,
        fit.fit.seconds,
        fit.fit.converged,
        fit.fit.warnings
    );
    (fit, sc)
}

#[test]
fn compressed_objectives_recover_a_high_dynamic_range_material() {
    let (l2, l2_score) = run(Objective::L2, 1);
    for objective in [Objective::Log, Objective::Cbrt] {
        let (fit, sc) = run(objective, 1);
        let p = fit.front.unwrap();
        assert_finite(&p);
        assert_eq!(fit.fit.metric, objective.metric());
        // Recovery: the model is right and the noise is 3%, so truth error stays small
        // everywhere and the floor and the lobe shapes come back.
        assert!(sc.rel_rms < 0.03, "{objective}: rel_rms {}", sc.rel_rms);
        assert!(sc.log_rms < 0.01, "{objective}: log_rms {}", sc.log_rms);
        let t = truth();
        for (name, got, want, tol) in [
            ("kd", p.kd, t.kd, 0.03),
            ("alpha_r", p.alpha_r, t.alpha_r, 0.03),
            ("alpha_t", p.alpha_t, t.alpha_t, 0.03),
            ("eta ratio", p.eta_o / p.eta_i, 1.5, 0.01),
            (
                "kst*(1-f0t)",
                p.kst * (1.0 - p.f0t),
                t.kst * (1.0 - t.f0t),
                0.03,
            ),
        ] {
            assert!(
                ((got - want) / want).abs() < tol,
                "{objective}: {name} {got} vs truth {want}"
            );
        }
        assert!(
            fit.fit.converged,
            "{objective}: not converged: {:?}",
            fit.fit.warnings
        );
        // Where compression should matter it does: the diffuse floor is better, so the
        // low-value metric is better than L2's.
        let l2_kd = l2.front.unwrap().kd;
        assert!(
            (p.kd - t.kd).abs() < (l2_kd - t.kd).abs(),
            "{objective}: kd {} no closer to {} than L2's {l2_kd}",
            p.kd,
            t.kd
        );
        assert!(
            sc.log_rms < 0.7 * l2_score.log_rms,
            "{objective}: log_rms {} not clearly below L2's {}",
            sc.log_rms,
            l2_score.log_rms
        );
    }
}

#[test]
fn compressed_objectives_are_deterministic_for_a_seed() {
    for objective in [Objective::Log, Objective::Cbrt] {
        let (a, _) = run(objective, 7);
        let (b, _) = run(objective, 7);
        assert_eq!(
            a.front.unwrap().to_array(),
            b.front.unwrap().to_array(),
            "{objective}: two runs with seed 7 differ"
        );
        assert_eq!(a.fit.objective.to_bits(), b.fit.objective.to_bits());
        assert_eq!(a.fit.per_incident, b.fit.per_incident);
    }
}

/// `goniod fit walter --objective log|cbrt` names the metric in PARAMS.json `fit.metric`.
#[test]
fn cli_reports_the_compressed_metric() {
    let dir = common::tempdir();
    let mut pl = plan(front(&[0.0, 30.0]), 1.5, 0.03, 43);
    pl.along_deg = 1.5;
    let s = synth(&truth(), &pl);
    let mut files = Vec::new();
    for (k, set) in s.sets.iter().enumerate() {
        let p = dir.path().join(format!("m{k}.txt"));
        let mut f = std::fs::File::create(&p).unwrap();
        let h = WriteHeader {
            sample_name: Some("high dynamic range".into()),
            format: WriteFormat::Bsdf,
        };
        write(set, &h, &mut f).unwrap();
        files.push(p);
    }
    for (flag, metric) in [
        ("log", "ngan_log"),
        ("cbrt", "ngan_cbrt"),
        ("l2", "ngan_l2"),
    ] {
        let out = dir.path().join(format!("{flag}.json"));
        let r = Command::new(common::goniod_bin())
            .args(["fit", "walter", "--objective", flag, "--restarts", "2"])
            .args(&files)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(
            r.status.success(),
            "{flag}: {}",
            String::from_utf8_lossy(&r.stderr)
        );
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        assert_eq!(v["fit"]["metric"], metric, "{flag}");
        assert!(v["fit"]["objective"].as_f64().unwrap().is_finite());
        assert!(
            String::from_utf8_lossy(&r.stdout).contains(&format!("({metric})")),
            "{flag}: stdout does not name the metric"
        );
    }
}
