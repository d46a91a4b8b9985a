//! Controlled perturbations of measured data, as data (pure).
//!
//! A [`Perturbation`] is a kind and a level; [`apply`] turns a base scan into the perturbed
//! scan one trial fits. Every random choice comes from a counter-based generator keyed by the
//! trial's seed, the set's index and the sample's index
//! ([`crate::fit::walter::synth::uniform`]), so a trial is reproducible and does not depend on
//! thread scheduling. The perturbations act on [`IncidentSet`]s, not on a scan plan, so the
//! same code perturbs a synthetic scan (`--material`) and a measured one (`FILES...`).

use crate::bsdf::measured::IncidentSet;
use crate::bsdf::Dir;
use crate::fit::walter::synth::{normal, uniform};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// What is perturbed. The level's meaning depends on the kind (see [`Kind::unit`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Kind {
    /// Multiplicative Gaussian noise, level = relative standard deviation (0.03 = 3%).
    Noise,
    /// Fewer incident directions, level = k: keep one incident direction in k.
    Incident,
    /// Fewer samples per path, level = k: keep one sample in k along each set.
    Decimate,
    /// Spikes, level = the fraction of samples in each set that become outliers.
    Outliers,
    /// A blind cone around the retro direction, level = its radius in degrees.
    Blind,
}

impl Kind {
    pub const ALL: [Kind; 5] = [
        Kind::Noise,
        Kind::Incident,
        Kind::Decimate,
        Kind::Outliers,
        Kind::Blind,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Kind::Noise => "noise",
            Kind::Incident => "incident",
            Kind::Decimate => "decimate",
            Kind::Outliers => "outliers",
            Kind::Blind => "blind",
        }
    }

    /// The axis label of a chart of this kind (with the level's unit).
    pub fn unit(self) -> &'static str {
        match self {
            Kind::Noise => "relative noise sd (%)",
            Kind::Incident => "incident directions: keep 1 in k (k)",
            Kind::Decimate => "samples per path: keep 1 in k (k)",
            Kind::Outliers => "outlier fraction of samples (%)",
            Kind::Blind => "blind cone radius around retro direction (deg)",
        }
    }

    /// The level as shown on a chart axis (percent for fractions).
    pub fn axis_value(self, level: f64) -> f64 {
        match self {
            Kind::Noise | Kind::Outliers => 100.0 * level,
            _ => level,
        }
    }

    /// The level as a table entry.
    pub fn label(self, level: f64) -> String {
        match self {
            Kind::Noise | Kind::Outliers => format!("{}%", fmt_num(100.0 * level)),
            Kind::Incident => format!("1/{}", fmt_num(level)),
            Kind::Decimate => format!("x{}", fmt_num(level)),
            Kind::Blind => format!("{} deg", fmt_num(level)),
        }
    }

    /// The level that changes nothing.
    pub fn neutral(self) -> f64 {
        match self {
            Kind::Incident | Kind::Decimate => 1.0,
            _ => 0.0,
        }
    }
}

fn fmt_num(x: f64) -> String {
    let s = format!("{x:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

impl fmt::Display for Kind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Kind {
    type Err = String;
    fn from_str(s: &str) -> Result<Kind, String> {
        Kind::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| {
                format!("unknown perturbation `{s}` (expected noise, incident, decimate, outliers or blind)")
            })
    }
}

/// One perturbation: a kind at a level.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Perturbation {
    pub kind: Kind,
    pub level: f64,
}

/// How much an outlier exceeds its sample (see [`add_outliers`]).
pub const OUTLIER_FACTOR: f64 = 20.0;

/// Why a perturbation level is invalid.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PerturbError {
    #[error("{kind} level {level}: {why}")]
    BadLevel {
        kind: Kind,
        level: f64,
        why: &'static str,
    },
}

impl Perturbation {
    /// Checks the level is meaningful for the kind.
    pub fn validate(&self) -> Result<(), PerturbError> {
        let bad = |why| {
            Err(PerturbError::BadLevel {
                kind: self.kind,
                level: self.level,
                why,
            })
        };
        let l = self.level;
        if !l.is_finite() {
            return bad("not a finite number");
        }
        match self.kind {
            Kind::Noise if !(0.0..=1.0).contains(&l) => bad("noise must be in 0..1"),
            Kind::Outliers if !(0.0..=0.5).contains(&l) => bad("fraction must be in 0..0.5"),
            Kind::Incident | Kind::Decimate if l < 1.0 || l.fract() != 0.0 => {
                bad("k must be a whole number >= 1")
            }
            Kind::Blind if !(0.0..=90.0).contains(&l) => bad("radius must be in 0..90 degrees"),
            _ => Ok(()),
        }
    }
}

/// Applies `noise` (the trial's noise: the level itself for [`Kind::Noise`], the study's
/// baseline otherwise) and the perturbation `p` to `base`, with the trial's `seed`.
pub fn apply(base: &[IncidentSet], p: Perturbation, noise: f64, seed: u64) -> Vec<IncidentSet> {
    let mut sets: Vec<IncidentSet> = match p.kind {
        Kind::Incident => keep_incident(base, p.level as usize, seed),
        _ => base.to_vec(),
    };
    let noise = if p.kind == Kind::Noise {
        p.level
    } else {
        noise
    };
    match p.kind {
        Kind::Decimate => decimate(&mut sets, p.level as usize, seed),
        Kind::Blind => blind_zone(&mut sets, p.level),
        _ => {}
    }
    add_noise(&mut sets, noise, seed);
    if p.kind == Kind::Outliers {
        add_outliers(&mut sets, p.level, OUTLIER_FACTOR, seed);
    }
    sets
}

/// Multiplies every value by `1 + sd * N(0, 1)` (a relative error, as the pgII's ~3%).
pub fn add_noise(sets: &mut [IncidentSet], sd: f64, seed: u64) {
    if sd == 0.0 {
        return;
    }
    for (k, s) in sets.iter_mut().enumerate() {
        for (j, x) in s.samples.iter_mut().enumerate() {
            x.value *= 1.0 + sd * normal(seed ^ 0x6E01_5E00, k as u64, j as u64);
        }
    }
}

/// The distinct incident directions of `sets`, in a fixed order (by theta, then phi), so the
/// choice of which to keep does not depend on the order the files were given in.
pub fn incident_directions(sets: &[IncidentSet]) -> Vec<Dir> {
    let mut dirs: Vec<Dir> = Vec::new();
    for s in sets {
        if !dirs.iter().any(|d| d.angle_to(s.incident) < 1e-6) {
            dirs.push(s.incident);
        }
    }
    dirs.sort_by(|a, b| {
        let (x, y) = (a.angles(), b.angles());
        x.theta.total_cmp(&y.theta).then(x.phi.total_cmp(&y.phi))
    });
    dirs
}

/// Keeps one incident direction in `k` (all hemispheres measured at it), starting from an
/// offset chosen by the seed, so different seeds drop different directions.
pub fn keep_incident(sets: &[IncidentSet], k: usize, seed: u64) -> Vec<IncidentSet> {
    let k = k.max(1);
    let dirs = incident_directions(sets);
    let offset = (uniform(seed, 0x1C1D, 0) * k as f64) as usize % k;
    let kept: Vec<Dir> = dirs
        .iter()
        .enumerate()
        .filter(|(i, _)| i % k == offset)
        .map(|(_, &d)| d)
        .collect();
    sets.iter()
        .filter(|s| kept.iter().any(|d| d.angle_to(s.incident) < 1e-6))
        .cloned()
        .collect()
}

/// Keeps one sample in `k` in each set, in the set's order (the order the detector swept its
/// paths, for synthetic scans and pgII exports alike), from a seed-chosen offset.
pub fn decimate(sets: &mut [IncidentSet], k: usize, seed: u64) {
    let k = k.max(1);
    if k == 1 {
        return;
    }
    for (i, s) in sets.iter_mut().enumerate() {
        let offset = (uniform(seed, 0xDEC1, i as u64) * k as f64) as usize % k;
        let kept = s
            .samples
            .iter()
            .enumerate()
            .filter(|(j, _)| j % k == offset)
            .map(|(_, &x)| x)
            .collect();
        s.samples = kept;
    }
}

/// Removes every sample within `radius_deg` of the retro direction (the incident direction
/// itself), where the detector head shadows the beam.
pub fn blind_zone(sets: &mut [IncidentSet], radius_deg: f64) {
    if radius_deg <= 0.0 {
        return;
    }
    let r = radius_deg.to_radians();
    for s in sets.iter_mut() {
        let inc = s.incident;
        s.samples.retain(|x| x.outgoing.angle_to(inc) >= r);
    }
}

/// Turns `round(fraction * n)` distinct samples of each set into spikes:
/// `value = factor * (|value| + mean |value| of the set)`. The set's mean is added so that
/// samples where the material is dark (a zero transmission, say) spike too, as a detector
/// glitch would. Returns how many samples were changed.
pub fn add_outliers(sets: &mut [IncidentSet], fraction: f64, factor: f64, seed: u64) -> usize {
    let mut changed = 0;
    for (i, s) in sets.iter_mut().enumerate() {
        let n = s.samples.len();
        let m = ((fraction * n as f64).round() as usize).min(n);
        if m == 0 {
            continue;
        }
        let mean = s.samples.iter().map(|x| x.value.abs()).sum::<f64>() / n as f64;
        // Partial Fisher-Yates: the first m entries of a seeded shuffle, all distinct.
        let mut idx: Vec<usize> = (0..n).collect();
        for j in 0..m {
            let r = j
                + ((uniform(seed ^ 0x0071_1E25, i as u64, j as u64) * (n - j) as f64) as usize)
                    .min(n - j - 1);
            idx.swap(j, r);
            let x = &mut s.samples[idx[j]];
            x.value = factor * (x.value.abs() + mean);
        }
        changed += m;
    }
    changed
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::measured::Sample;
    use crate::bsdf::{Angles, Component, Hemisphere, Side};

    fn sets(values: f64) -> Vec<IncidentSet> {
        [0.0, 20.0, 40.0, 60.0, 80.0, 10.0]
            .iter()
            .map(|&t| {
                let inc = Angles::new(t, 0.0).dir();
                IncidentSet {
                    incident: inc,
                    component: Component::new(Side::Front, Hemisphere::Reflection),
                    samples: (0..2000)
                        .map(|j| Sample {
                            outgoing: Angles::new(
                                (j % 89) as f64,
                                (j as f64 * 7.3).rem_euclid(360.0),
                            )
                            .dir(),
                            value: values,
                        })
                        .collect(),
                    label: None,
                }
            })
            .collect()
    }

    #[test]
    fn noise_level_is_measured_back() {
        for sd in [0.01, 0.05, 0.1] {
            let mut s = sets(2.0);
            add_noise(&mut s, sd, 7);
            let rel: Vec<f64> = s
                .iter()
                .flat_map(|x| x.samples.iter().map(|y| y.value / 2.0 - 1.0))
                .collect();
            let mean = rel.iter().sum::<f64>() / rel.len() as f64;
            let got =
                (rel.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / rel.len() as f64).sqrt();
            assert!((got / sd - 1.0).abs() < 0.05, "sd {sd}: measured {got}");
            assert!(mean.abs() < 3.0 * sd / (rel.len() as f64).sqrt() * 2.0);
        }
    }

    #[test]
    fn apply_is_deterministic_and_seeds_differ() {
        let base = sets(1.0);
        let p = Perturbation {
            kind: Kind::Outliers,
            level: 0.02,
        };
        assert_eq!(apply(&base, p, 0.03, 5), apply(&base, p, 0.03, 5));
        assert_ne!(apply(&base, p, 0.03, 5), apply(&base, p, 0.03, 6));
    }

    #[test]
    fn decimation_keeps_one_in_k() {
        for k in [1, 2, 4] {
            let mut s = sets(1.0);
            decimate(&mut s, k, 3);
            for x in &s {
                assert_eq!(x.samples.len(), 2000 / k);
            }
        }
    }

    #[test]
    fn incident_subset_keeps_one_in_k_whole() {
        let base = sets(1.0);
        for (k, want) in [(1, 6), (2, 3), (3, 2)] {
            for seed in 0..6 {
                let s = keep_incident(&base, k, seed);
                assert_eq!(incident_directions(&s).len(), want, "k {k}");
                assert!(s.iter().all(|x| x.samples.len() == 2000));
            }
        }
        // Different seeds pick different subsets.
        let a: Vec<_> = (0..8)
            .map(|seed| {
                incident_directions(&keep_incident(&base, 2, seed))[0]
                    .angles()
                    .theta
            })
            .collect();
        assert!(a.iter().any(|&t| t != a[0]), "{a:?}");
    }

    #[test]
    fn blind_zone_empties_the_cone() {
        let mut s = sets(1.0);
        let before: usize = s.iter().map(|x| x.samples.len()).sum();
        blind_zone(&mut s, 10.0);
        let after: usize = s.iter().map(|x| x.samples.len()).sum();
        assert!(after < before);
        for x in &s {
            assert!(x
                .samples
                .iter()
                .all(|y| y.outgoing.angle_to(x.incident).to_degrees() >= 10.0));
        }
    }

    #[test]
    fn outliers_count_exactly() {
        let mut s = sets(1.0);
        let n = add_outliers(&mut s, 0.02, 20.0, 9);
        assert_eq!(n, 6 * 40);
        let spiked = s
            .iter()
            .flat_map(|x| x.samples.iter())
            .filter(|y| y.value != 1.0)
            .count();
        assert_eq!(spiked, n);
        assert!(s
            .iter()
            .flat_map(|x| x.samples.iter())
            .filter(|y| y.value != 1.0)
            .all(|y| y.value == 40.0));
    }

    #[test]
    fn bad_levels_are_named() {
        let e = Perturbation {
            kind: Kind::Decimate,
            level: 1.5,
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("decimate") && e.contains("1.5"), "{e}");
        assert!(Perturbation {
            kind: Kind::Noise,
            level: 0.1
        }
        .validate()
        .is_ok());
        assert_eq!("blind".parse::<Kind>(), Ok(Kind::Blind));
        assert!("wobble".parse::<Kind>().is_err());
    }
}
