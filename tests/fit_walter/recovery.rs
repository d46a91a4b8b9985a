//! Recovery of known Walter parameters from pgII-like synthetic scans (issue 6, "Must show").

use crate::fit_walter_support;

use fit_walter_support::*;
use goniod::bsdf::walter::WalterModel;
use goniod::fit::metrics::score;
use goniod::fit::walter::{fit_weighted, FitOptions};

#[test]
fn noise_free_scans_give_the_true_parameters() {
    let incident = front(&[0.0, 20.0, 40.0, 60.0]);
    for (name, truth) in materials() {
        let plan = plan(incident.clone(), truth.eta_o, 0.0, 3);
        let s = synth(&truth, &plan);
        let fit = fit_weighted(&s.sets, &s.weights, &FitOptions::default()).unwrap();
        let p = fit.front.expect("front parameters");
        assert_finite(&p);
        assert!(fit.back.is_none());
        let (which, err) = worst_relative(&truth, &p);
        eprintln!(
            "{name}: {} samples, {:.2} s, worst {which} {:.2e}, converged {}, warnings {:?}",
            fit.fit.samples, fit.fit.seconds, err, fit.fit.converged, fit.fit.warnings
        );
        assert!(
            err < 0.01,
            "{name}: {which} off by {err:.3e}\ntruth {truth:?}\nfit {p:?}"
        );
        assert!(fit.fit.converged, "{name}: {:?}", fit.details);
        assert_eq!(p.eta_i, 1.0);
        let eta = p.eta_o;
        assert!((p.f0t - ((eta - 1.0) / (eta + 1.0)).powi(2)).abs() < 1e-15);
    }
}

#[test]
fn three_percent_noise_scores_below_two_percent() {
    let incident = front(&[0.0, 20.0, 40.0, 60.0]);
    for (name, truth) in materials() {
        let plan = plan(incident.clone(), truth.eta_o, 0.03, 5);
        let s = synth(&truth, &plan);
        let fit = fit_weighted(&s.sets, &s.weights, &FitOptions::default()).unwrap();
        let p = fit.front.expect("front parameters");
        assert_finite(&p);
        let truth_m = WalterModel {
            front: Some(truth),
            back: None,
        };
        let sc = score(&truth_m, &fit.model(), &incident, 32).unwrap();
        eprintln!(
            "{name}: rel_rms {:.4} log_rms {:.4} hemi max {:.2e}; fit {p:?}; warnings {:?}",
            sc.rel_rms, sc.log_rms, sc.hemi_abs_err_max, fit.fit.warnings
        );
        assert!(sc.rel_rms < 0.02, "{name}: rel_rms {}", sc.rel_rms);
        assert!(fit.fit.per_incident.iter().all(|x| x.rel_rms < 0.1));
    }
}
