//! Truth metrics shared by the fitting routes: how far a model is from a reference
//! BSDF, measured the same way for the Walter fit and the Ward route so their numbers compare.
//!
//! For each incident direction the outgoing directions are the centres of an `n × n`
//! Shirley-Chiu grid on each hemisphere (reflection and transmission). The grid is uniform in
//! projected solid angle, so a plain sum over cells is already a cosine-weighted integral and no
//! per-direction weight is needed; that is why the metrics below have no `cos θo` factor.
//!
//! * `rel_rms = sqrt(Σi cosθi Σo (f̂−f)² / Σi cosθi Σo f²)`
//! * `log_rms = sqrt(Σi cosθi Σo log10²((f̂+ε)/(f+ε)) / Σi cosθi N)`, `ε = 0.01/π`, `N = 2n²`
//!   the outgoing directions per incident direction (both hemispheres);
//! * `hemi_abs_err_mean` / `hemi_abs_err_max`: mean and max over incident directions and the two
//!   hemispheres of `|π/n² Σo f̂ − π/n² Σo f|` (the error in hemispherical reflectance or
//!   transmittance).
//!
//! `cosθi` is `|cos θi|`, so back incidence weighs like front incidence. Note the Walter fit's
//! Ngan objective weighs residuals by `cos² θi` (it squares `(f̂−f) cos θi`), while `rel_rms`
//! weighs squared errors by `cos θi` (the incident irradiance): the two are different numbers on
//! purpose, the first is what the fit minimises, the second is what a renderer sees.

use crate::bsdf::shirley_chiu::square_to_dir;
use crate::bsdf::{Bsdf, Dir, Hemisphere};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use thiserror::Error;

/// The log-metric floor, 1% of a white Lambertian's BSDF: below it differences do not matter.
pub const LOG_EPS: f64 = 0.01 / PI;

/// The default Shirley-Chiu grid size per hemisphere.
pub const DEFAULT_GRID: usize = 32;

/// The four truth metrics, with the JSON keys `goniod score` prints and reports read.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    pub rel_rms: f64,
    pub log_rms: f64,
    pub hemi_abs_err_mean: f64,
    pub hemi_abs_err_max: f64,
}

/// The sums behind the metrics for one incident direction, plus its own scores.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct IncidentScore {
    /// Incident theta in degrees (above 90 for back incidence).
    pub theta: f64,
    /// Incident phi in degrees.
    pub phi: f64,
    /// `sqrt(Σo (f̂−f)² / Σo f²)` for this direction (0 when both are zero).
    pub rel_rms: f64,
    /// `sqrt(Σo log10² ((f̂+ε)/(f+ε)) / N)` for this direction.
    pub log_rms: f64,
    /// `|π/n² Σo f̂ − π/n² Σo f|` for reflection and transmission.
    pub hemi_abs_err: [f64; 2],
    #[serde(skip)]
    sums: Sums,
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Sums {
    sq_err: f64,
    sq_truth: f64,
    sq_log: f64,
    count: f64,
}

/// Why scores could not be computed.
#[derive(Debug, Error, PartialEq)]
pub enum MetricsError {
    #[error("no incident directions to score")]
    NoIncident,
    #[error("grid size must be at least 1, got {0}")]
    BadGrid(usize),
    #[error("incident direction {index} is parallel to the surface (theta 90): it has no side")]
    GrazingIncident { index: usize },
    #[error(
        "the {which} model returned a non-finite value at incident {incident}, outgoing {outgoing}"
    )]
    NonFinite {
        which: &'static str,
        incident: String,
        outgoing: String,
    },
    #[error("the reference is zero everywhere on the grid, so rel_rms is undefined")]
    ZeroTruth,
}

/// Scores with the per-incident breakdown.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScoreReport {
    pub scores: Scores,
    pub per_incident: Vec<IncidentScore>,
}

/// Truth metrics of `model` against `truth` over `incident` directions on an `n × n` grid.
pub fn score(
    truth: &dyn Bsdf,
    model: &dyn Bsdf,
    incident: &[Dir],
    n: usize,
) -> Result<Scores, MetricsError> {
    score_report(truth, model, incident, n).map(|r| r.scores)
}

/// As [`score`], with each incident direction's own numbers.
pub fn score_report(
    truth: &dyn Bsdf,
    model: &dyn Bsdf,
    incident: &[Dir],
    n: usize,
) -> Result<ScoreReport, MetricsError> {
    if incident.is_empty() {
        return Err(MetricsError::NoIncident);
    }
    if n == 0 {
        return Err(MetricsError::BadGrid(n));
    }
    if let Some(index) = incident.iter().position(|d| d.z() == 0.0) {
        return Err(MetricsError::GrazingIncident { index });
    }
    let per_incident = incident
        .par_iter()
        .map(|&i| score_one(truth, model, i, n))
        .collect::<Result<Vec<_>, _>>()?;

    let (mut num, mut den, mut logn, mut logd) = (0.0, 0.0, 0.0, 0.0);
    let (mut hsum, mut hmax) = (0.0f64, 0.0f64);
    for (s, &i) in per_incident.iter().zip(incident) {
        let c = i.z().abs();
        num += c * s.sums.sq_err;
        den += c * s.sums.sq_truth;
        logn += c * s.sums.sq_log;
        logd += c * s.sums.count;
        for h in s.hemi_abs_err {
            hsum += h;
            hmax = hmax.max(h);
        }
    }
    if den <= 0.0 {
        return Err(MetricsError::ZeroTruth);
    }
    let scores = Scores {
        rel_rms: (num / den).sqrt(),
        log_rms: (logn / logd).sqrt(),
        hemi_abs_err_mean: hsum / (2 * per_incident.len()) as f64,
        hemi_abs_err_max: hmax,
    };
    Ok(ScoreReport {
        scores,
        per_incident,
    })
}

fn score_one(
    truth: &dyn Bsdf,
    model: &dyn Bsdf,
    i: Dir,
    n: usize,
) -> Result<IncidentScore, MetricsError> {
    let inv = 1.0 / n as f64;
    let mut sums = Sums::default();
    let mut hemi = [0.0; 2];
    for (h, kind) in [Hemisphere::Reflection, Hemisphere::Transmission]
        .into_iter()
        .enumerate()
    {
        let (mut st, mut sm) = (0.0, 0.0);
        for iy in 0..n {
            for ix in 0..n {
                let o = square_to_dir(i, kind, (ix as f64 + 0.5) * inv, (iy as f64 + 0.5) * inv);
                let f = truth.eval(i, o);
                let fh = model.eval(i, o);
                for (which, v) in [("reference", f), ("scored", fh)] {
                    if !v.is_finite() {
                        return Err(MetricsError::NonFinite {
                            which,
                            incident: i.angles().to_string(),
                            outgoing: o.angles().to_string(),
                        });
                    }
                }
                sums.sq_err += (fh - f) * (fh - f);
                sums.sq_truth += f * f;
                let l = ((fh + LOG_EPS).max(f64::MIN_POSITIVE)
                    / (f + LOG_EPS).max(f64::MIN_POSITIVE))
                .log10();
                sums.sq_log += l * l;
                sums.count += 1.0;
                st += f;
                sm += fh;
            }
        }
        hemi[h] = (PI * inv * inv * (sm - st)).abs();
    }
    let a = i.angles();
    Ok(IncidentScore {
        theta: a.theta,
        phi: a.phi,
        rel_rms: if sums.sq_truth > 0.0 {
            (sums.sq_err / sums.sq_truth).sqrt()
        } else if sums.sq_err > 0.0 {
            f64::INFINITY
        } else {
            0.0
        },
        log_rms: (sums.sq_log / sums.count).sqrt(),
        hemi_abs_err: hemi,
        sums,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::walter::{WalterModel, WalterParams};
    use crate::bsdf::{Angles, Component};

    struct Lambert(f64);
    impl Bsdf for Lambert {
        fn eval(&self, _i: Dir, _o: Dir) -> f64 {
            self.0
        }
        fn components(&self) -> Vec<Component> {
            Component::ALL.to_vec()
        }
        fn describe(&self) -> String {
            "constant".into()
        }
    }

    fn dirs() -> Vec<Dir> {
        vec![Angles::new(0.0, 0.0).dir(), Angles::new(60.0, 30.0).dir()]
    }

    #[test]
    fn identical_models_score_zero() {
        let p = WalterParams {
            kd: 0.2,
            ksr: 0.5,
            f0r: 0.04,
            alpha_r: 0.2,
            kst: 0.5,
            eta_i: 1.0,
            eta_o: 1.5,
            f0t: 0.04,
            alpha_t: 0.3,
        };
        let m = WalterModel::both_sides(p);
        let s = score(&m, &m, &dirs(), 16).unwrap();
        assert_eq!(s.rel_rms, 0.0);
        assert_eq!(s.log_rms, 0.0);
        assert_eq!(s.hemi_abs_err_max, 0.0);
    }

    #[test]
    fn constant_scale_gives_known_values() {
        // f̂ = 1.1 f everywhere: rel_rms 0.1; hemispherical error 0.1 * pi * f on each side.
        let f = 0.2;
        let s = score(&Lambert(f), &Lambert(1.1 * f), &dirs(), 8).unwrap();
        assert!((s.rel_rms - 0.1).abs() < 1e-12, "{s:?}");
        let l = ((1.1 * f + LOG_EPS) / (f + LOG_EPS)).log10();
        assert!((s.log_rms - l).abs() < 1e-12);
        assert!((s.hemi_abs_err_mean - 0.1 * PI * f).abs() < 1e-12);
        assert!((s.hemi_abs_err_max - 0.1 * PI * f).abs() < 1e-12);
    }

    #[test]
    fn json_keys_are_exact() {
        let s = score(&Lambert(0.1), &Lambert(0.2), &dirs(), 4).unwrap();
        let v = serde_json::to_value(s).unwrap();
        let mut keys: Vec<_> = v.as_object().unwrap().keys().cloned().collect();
        keys.sort();
        assert_eq!(
            keys,
            [
                "hemi_abs_err_max",
                "hemi_abs_err_mean",
                "log_rms",
                "rel_rms"
            ]
        );
    }

    #[test]
    fn back_incidence_weighs_by_abs_cos() {
        // One front and one back direction with equal |cos|: the errors average.
        let i = [Angles::new(30.0, 0.0).dir(), Angles::new(150.0, 0.0).dir()];
        let s = score(&Lambert(1.0), &Lambert(1.2), &i, 4).unwrap();
        assert!((s.rel_rms - 0.2).abs() < 1e-12);
    }

    #[test]
    fn bad_input_is_an_error() {
        assert_eq!(
            score(&Lambert(1.0), &Lambert(1.0), &[], 4),
            Err(MetricsError::NoIncident)
        );
        assert_eq!(
            score(&Lambert(1.0), &Lambert(1.0), &dirs(), 0),
            Err(MetricsError::BadGrid(0))
        );
        assert_eq!(
            score(&Lambert(0.0), &Lambert(1.0), &dirs(), 4),
            Err(MetricsError::ZeroTruth)
        );
    }
}
