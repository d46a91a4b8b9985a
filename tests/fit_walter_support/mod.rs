//! Shared helpers of the Walter fit tests: parameter sets, pgII-like synthetic scans and
//! comparisons of identifiable combinations.
#![allow(dead_code)]

use goniod::bsdf::walter::{WalterModel, WalterParams};
use goniod::bsdf::{Angles, Dir, Hemisphere};
use goniod::fit::walter::synth::{scan, ScanPlan, SynthScan};

pub fn params(
    kd: f64,
    ksr: f64,
    f0r: f64,
    alpha_r: f64,
    kst: f64,
    eta: f64,
    alpha_t: f64,
) -> WalterParams {
    WalterParams {
        kd,
        ksr,
        f0r,
        alpha_r,
        kst,
        eta_i: 1.0,
        eta_o: eta,
        f0t: 0.04,
        alpha_t,
    }
}

/// Five materials: rough and smooth, eta ratios 1.05, 1.5 and 2.5, diffuse-dominated.
pub fn materials() -> Vec<(&'static str, WalterParams)> {
    vec![
        ("rough-glass", params(0.05, 0.8, 0.05, 0.3, 0.6, 1.5, 0.35)),
        (
            "smooth-glass",
            params(0.02, 1.0, 0.04, 0.03, 0.9, 1.5, 0.05),
        ),
        ("thin-sheet", params(0.1, 0.5, 0.1, 0.1, 0.8, 1.05, 0.2)),
        ("high-index", params(0.2, 0.4, 0.2, 0.15, 0.5, 2.5, 0.15)),
        ("paper", params(0.7, 0.1, 0.04, 0.5, 0.05, 1.3, 0.6)),
    ]
}

pub fn front(thetas: &[f64]) -> Vec<Dir> {
    thetas.iter().map(|&t| Angles::new(t, 0.0).dir()).collect()
}

/// A small pgII-like plan: 3 degree paths, 0.5 degree along, 0.2 degree peak patches.
pub fn plan(incident: Vec<Dir>, eta: f64, noise: f64, seed: u64) -> ScanPlan {
    ScanPlan {
        incident,
        hemispheres: vec![Hemisphere::Reflection, Hemisphere::Transmission],
        path_spacing_deg: 3.0,
        along_deg: 0.5,
        peak_patch: Some((3.0, 0.2)),
        patch_eta: eta,
        blind_deg: 3.0,
        max_theta_deg: 88.0,
        noise,
        seed,
    }
}

pub fn synth(p: &WalterParams, plan: &ScanPlan) -> SynthScan {
    scan(&WalterModel::both_sides(*p), plan)
}

/// The identifiable combinations: kd, ksr f0r, ksr (1 − f0r), alpha_r, kst (1 − f0t), alpha_t,
/// eta_o / eta_i.
pub fn identifiable(p: &WalterParams) -> [(&'static str, f64); 7] {
    [
        ("kd", p.kd),
        ("ksr*f0r", p.ksr * p.f0r),
        ("ksr*(1-f0r)", p.ksr * (1.0 - p.f0r)),
        ("alpha_r", p.alpha_r),
        ("kst*(1-f0t)", p.kst * (1.0 - p.f0t)),
        ("alpha_t", p.alpha_t),
        ("eta ratio", p.eta_o / p.eta_i),
    ]
}

/// Largest relative difference among the identifiable combinations, with its name.
pub fn worst_relative(truth: &WalterParams, fit: &WalterParams) -> (&'static str, f64) {
    identifiable(truth)
        .iter()
        .zip(identifiable(fit))
        .map(|(a, b)| (a.0, ((b.1 - a.1) / a.1).abs()))
        .fold(("", 0.0), |acc, x| if x.1 > acc.1 { x } else { acc })
}

pub fn assert_finite(p: &WalterParams) {
    for v in p.to_array() {
        assert!(v.is_finite(), "non-finite parameter in {p:?}");
    }
    p.validate().expect("valid parameters");
}
