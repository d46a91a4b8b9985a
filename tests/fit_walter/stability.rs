//! Stability of the Walter fit where methods fail (issue 6, "Must show"): each case ends with
//! finite parameters, a `converged` flag that tells the truth, and a warning naming the problem.

use crate::fit_walter_support;

use fit_walter_support::*;
use goniod::bsdf::walter::WalterModel;
use goniod::bsdf::{Angles, Dir, Hemisphere, Side};
use goniod::fit::metrics::score;
use goniod::fit::walter::synth::{scan, uniform, SynthScan};
use goniod::fit::walter::{FitOptions, Prepared, WalterFit, WarningCode};
use goniod::formats::material::preset;

fn run(s: &SynthScan) -> (WalterFit, Prepared) {
    let mut prep = Prepared::new(&s.sets, &s.weights, &FitOptions::default()).unwrap();
    let fit = prep.fit();
    (fit, prep)
}

/// Checks the claims of a fit independently: every parameter finite; a claimed convergence
/// means no 1% move of any free nonlinear parameter lowers the objective; a failed one comes
/// with a NOT_CONVERGED warning; the report serialises without NaN.
fn assert_truthful(fit: &WalterFit, prep: &Prepared) {
    for p in [fit.front, fit.back].into_iter().flatten() {
        assert_finite(&p);
    }
    assert!(fit.fit.objective.is_finite());
    let json = serde_json::to_string(&fit.params_file()).unwrap();
    assert!(!json.contains("NaN") && !json.contains("null,\"fit\"") || fit.back.is_none());
    if !fit.fit.converged {
        assert!(
            fit.has_warning(WarningCode::NotConverged),
            "not converged but no warning: {:?}",
            fit.fit.warnings
        );
        return;
    }
    for d in &fit.details {
        let p = if d.side == Side::Front {
            fit.front
        } else {
            fit.back
        }
        .unwrap();
        let eta = p.eta_o / p.eta_i;
        let (base, _) = prep.profile(d.side, p.alpha_r, p.alpha_t, eta);
        let mut moves = Vec::new();
        if !d.reflection.empty {
            moves.push((p.alpha_r * 1.01, p.alpha_t, eta));
            moves.push((p.alpha_r / 1.01, p.alpha_t, eta));
        }
        if !d.transmission.empty {
            moves.push((p.alpha_r, p.alpha_t * 1.01, eta));
            moves.push((p.alpha_r, p.alpha_t / 1.01, eta));
            moves.push((p.alpha_r, p.alpha_t, 1.0 + (eta - 1.0) * 1.01));
            moves.push((p.alpha_r, p.alpha_t, 1.0 + (eta - 1.0) / 1.01));
        }
        for (ar, at, e) in moves {
            if !(0.0015..=1.0).contains(&ar)
                || !(0.0015..=1.0).contains(&at)
                || !(1e-3..=2.0).contains(&(e - 1.0))
            {
                continue;
            }
            let (v, _) = prep.profile(d.side, ar, at, e);
            assert!(
                v >= base * (1.0 - 1e-9),
                "claimed converged, but ({ar}, {at}, {e}) gives {v} < {base}"
            );
        }
    }
}

fn codes(fit: &WalterFit) -> Vec<WarningCode> {
    fit.fit.warnings.iter().map(|w| w.code).collect()
}

#[test]
fn eta_ratio_within_one_percent_of_one() {
    let truth = params(0.05, 0.5, 0.05, 0.15, 0.8, 1.005, 0.3);
    let s = synth(
        &truth,
        &plan(front(&[0.0, 20.0, 40.0, 60.0]), 1.005, 0.03, 7),
    );
    let (fit, prep) = run(&s);
    eprintln!("{:?}\n{:?}", fit.front, fit.fit.warnings);
    assert_truthful(&fit, &prep);
    let w = fit.warning(WarningCode::EtaNearOne).expect("ETA_NEAR_ONE");
    assert!(w.message.contains("within 2% of 1"), "{}", w.message);
    let p = fit.front.unwrap();
    assert!(p.eta_o > 1.0 && p.eta_o < 1.02, "{p:?}");
}

#[test]
fn narrow_peak_between_paths() {
    // alpha_r = 0.01: the lobe is ~0.6 degrees wide; rings at 1.5 + 3k degrees put every
    // mirror direction (15, 30, 45) half way between two paths; no peak patch.
    let truth = params(0.1, 1.0, 0.04, 0.01, 0.0, 1.5, 0.3);
    let mut pl = plan(front(&[15.0, 30.0, 45.0]), 1.5, 0.0, 9);
    pl.peak_patch = None;
    pl.along_deg = 0.2;
    pl.hemispheres = vec![Hemisphere::Reflection];
    let s = synth(&truth, &pl);
    let (fit, prep) = run(&s);
    eprintln!("{:?}\n{:?}", fit.front, fit.fit.warnings);
    assert_truthful(&fit, &prep);
    let w = fit
        .warning(WarningCode::PeakUnresolved)
        .expect("PEAK_UNRESOLVED");
    assert!(
        w.message.contains("between measured paths"),
        "{}",
        w.message
    );
    assert!(fit.has_warning(WarningCode::EmptyHemisphere));
}

#[test]
fn only_grazing_incidence() {
    let truth = params(0.05, 0.8, 0.05, 0.2, 0.6, 1.5, 0.25);
    let s = synth(&truth, &plan(front(&[75.0, 80.0, 84.0]), 1.5, 0.03, 11));
    let (fit, prep) = run(&s);
    eprintln!("{:?}\n{:?}", fit.front, fit.fit.warnings);
    assert_truthful(&fit, &prep);
    let w = fit.warning(WarningCode::GrazingOnly).expect("GRAZING_ONLY");
    assert!(w.message.contains("theta_i 75.0"), "{}", w.message);
}

#[test]
fn only_one_incident_direction() {
    let truth = params(0.05, 0.8, 0.05, 0.2, 0.6, 1.5, 0.25);
    let s = synth(&truth, &plan(front(&[30.0]), 1.5, 0.03, 13));
    let (fit, prep) = run(&s);
    eprintln!("{:?}\n{:?}", fit.front, fit.fit.warnings);
    assert_truthful(&fit, &prep);
    let w = fit.warning(WarningCode::FewIncident).expect("FEW_INCIDENT");
    assert!(
        w.message.contains("only 1 incident direction"),
        "{}",
        w.message
    );
    assert_eq!(fit.fit.per_incident.len(), 1);
}

#[test]
fn ten_percent_outliers() {
    let truth = params(0.05, 0.8, 0.05, 0.2, 0.6, 1.5, 0.25);
    let incident = front(&[0.0, 20.0, 40.0, 60.0]);
    let mut s = synth(&truth, &plan(incident.clone(), 1.5, 0.03, 17));
    let mut n = 0;
    for (k, set) in s.sets.iter_mut().enumerate() {
        for (j, x) in set.samples.iter_mut().enumerate() {
            if uniform(99, k as u64, j as u64) < 0.1 {
                x.value *= 3.0 + 7.0 * uniform(98, k as u64, j as u64);
                n += 1;
            }
        }
    }
    let (fit, prep) = run(&s);
    eprintln!("{n} outliers; {:?}\n{:?}", fit.front, fit.fit.warnings);
    assert_truthful(&fit, &prep);
    let w = fit.warning(WarningCode::Outliers).expect("OUTLIERS");
    assert!(w.message.contains("excluded"), "{}", w.message);
    let sc = score(&WalterModel::both_sides(truth), &fit.model(), &incident, 32).unwrap();
    assert!(sc.rel_rms < 0.05, "rel_rms after rejection {}", sc.rel_rms);
}

#[test]
fn an_empty_hemisphere() {
    // An opaque sample: transmission measured but all zero.
    let truth = params(0.3, 0.5, 0.05, 0.2, 0.0, 1.5, 0.25);
    let s = synth(&truth, &plan(front(&[0.0, 30.0, 60.0]), 1.5, 0.03, 19));
    let (fit, prep) = run(&s);
    eprintln!("{:?}\n{:?}", fit.front, fit.fit.warnings);
    assert_truthful(&fit, &prep);
    let w = fit
        .warning(WarningCode::EmptyHemisphere)
        .expect("EMPTY_HEMISPHERE");
    assert!(w.message.contains("front transmission"), "{}", w.message);
    let p = fit.front.unwrap();
    assert_eq!(p.kst, 0.0);
    assert!(fit.fit.converged);
}

#[test]
fn anisotropic_redirecting_film() {
    let incident: Vec<Dir> = [(0.0, 0.0), (30.0, 0.0), (30.0, 90.0), (50.0, 180.0)]
        .iter()
        .map(|&(t, p)| Angles::new(t, p).dir())
        .collect();
    let mut pl = plan(incident, 1.0, 0.03, 23);
    pl.peak_patch = None;
    // The simulator's own preset: a beam bent 35 degrees about +X for every incident azimuth
    // over a weak diffuse body (config/materials/redirecting-film.toml).
    let film = preset("redirecting-film").expect("redirecting-film preset");
    let s = scan(&film, &pl);
    let (fit, prep) = run(&s);
    eprintln!("{:?}\n{:?}", fit.front, fit.fit.warnings);
    assert_truthful(&fit, &prep);
    let w = fit
        .warning(WarningCode::ModelMismatch)
        .expect("MODEL_MISMATCH");
    assert!(
        w.message
            .starts_with("model cannot represent this material: rel_rms"),
        "{}",
        w.message
    );
    assert!(w.message.contains("at theta_i"), "{}", w.message);
    assert!(codes(&fit).iter().all(|c| *c != WarningCode::Outliers));
}
