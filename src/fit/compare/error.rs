//! Error numbers of a candidate: the same three metrics whether the reference is the true
//! material (on a Shirley-Chiu grid) or held-out measurements (at their sample directions).
//!
//! Definitions follow [`crate::fit::metrics`], restricted to chosen components so a scene that
//! needs only front transmission is judged on front transmission:
//!
//! * `rel_rms = sqrt(Σi cosθi Σo w (f̂−f)² / Σi cosθi Σo w f²)`
//! * `log_rms = sqrt(Σi cosθi Σo w log10²((f̂+ε)/(f+ε)) / Σi cosθi Σo w)`, `ε = 0.01/π`
//! * `hemi_err`: the largest `|Σo w |cosθo| (f̂ − f)|` over incident directions and components
//!   (the error in hemispherical reflectance or transmittance).
//!
//! On the grid every cell has the same projected solid angle `π/n²` (weight 1 in the RMS
//! sums); at measured samples the RMS sums weigh each sample by its projected solid angle,
//! solid angle × |cosθo| ([`Sums::add_projected`]), so both references weigh directions alike.

use crate::bsdf::measured::{IncidentSet, Sample};
use crate::bsdf::shirley_chiu::square_to_dir;
use crate::bsdf::{Bsdf, Component, Dir};
use crate::fit::metrics::LOG_EPS;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// The three headline numbers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ErrorSummary {
    pub rel_rms: f64,
    pub log_rms: f64,
    pub hemi_err: f64,
}

/// Where an error number comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ErrorKind {
    /// Against the true material on a grid.
    Truth,
    /// Against a random share of the samples, held out of the fit.
    Samples,
    /// Against a whole incident direction, left out of the fit.
    Direction,
}

/// One incident direction's (and component's) numbers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IncidentError {
    pub theta: f64,
    pub phi: f64,
    pub component: String,
    pub kind: ErrorKind,
    pub rel_rms: f64,
    pub log_rms: f64,
    pub hemi_err: f64,
    /// `|cos θi|`, the weight of this direction in the summaries.
    #[serde(default)]
    pub weight: f64,
    /// The sums behind the numbers, so summaries over any subset are exact.
    #[serde(default)]
    pub sums: Sums,
}

/// Weighted sums of one incident direction and component.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Sums {
    pub sq_err: f64,
    pub sq_ref: f64,
    pub sq_log: f64,
    pub weight: f64,
    /// `Σ w |cosθo| (f̂ − f)`, scaled to the whole hemisphere.
    pub hemi_diff: f64,
}

impl Sums {
    /// Adds one reference/model pair with weight `w` at outgoing `|cos θo|`.
    pub fn add(&mut self, f: f64, fh: f64, w: f64, cos_o: f64) {
        self.sq_err += w * (fh - f) * (fh - f);
        self.sq_ref += w * f * f;
        let l = ((fh.max(0.0) + LOG_EPS) / (f.max(0.0) + LOG_EPS)).log10();
        self.sq_log += w * l * l;
        self.weight += w;
        self.hemi_diff += w * cos_o * (fh - f);
    }

    /// Adds one measured sample of solid angle `w` at `|cos θo|`: the RMS sums weigh it by
    /// its projected solid angle `w |cos θo|`, the hemispherical sum by the same.
    pub fn add_projected(&mut self, f: f64, fh: f64, w: f64, cos_o: f64) {
        let wp = w * cos_o;
        self.sq_err += wp * (fh - f) * (fh - f);
        self.sq_ref += wp * f * f;
        let l = ((fh.max(0.0) + LOG_EPS) / (f.max(0.0) + LOG_EPS)).log10();
        self.sq_log += wp * l * l;
        self.weight += wp;
        self.hemi_diff += wp * (fh - f);
    }

    fn rel(&self) -> f64 {
        if self.sq_ref > 0.0 {
            (self.sq_err / self.sq_ref).sqrt()
        } else if self.sq_err > 0.0 {
            f64::INFINITY
        } else {
            0.0
        }
    }
    fn log(&self) -> f64 {
        if self.weight > 0.0 {
            (self.sq_log / self.weight).sqrt()
        } else {
            0.0
        }
    }
}

impl IncidentError {
    /// Finishes the numbers of one direction from its sums.
    pub fn from_sums(incident: Dir, c: Component, kind: ErrorKind, sums: Sums) -> IncidentError {
        let a = incident.angles();
        IncidentError {
            theta: a.theta,
            phi: a.phi,
            component: c.name(),
            kind,
            rel_rms: sums.rel(),
            log_rms: sums.log(),
            hemi_err: sums.hemi_diff.abs(),
            weight: incident.z().abs(),
            sums,
        }
    }

    /// The incident direction.
    pub fn dir(&self) -> Dir {
        crate::bsdf::Angles::new(self.theta, self.phi).dir()
    }
}

/// Summary over several directions: the sums weighted by `|cos θi|`, `hemi_err` the largest.
pub fn summarise<'a>(items: impl IntoIterator<Item = &'a IncidentError>) -> ErrorSummary {
    let mut t = Sums::default();
    let mut hemi = 0.0f64;
    let mut any = false;
    for e in items {
        any = true;
        let c = e.weight;
        t.sq_err += c * e.sums.sq_err;
        t.sq_ref += c * e.sums.sq_ref;
        t.sq_log += c * e.sums.sq_log;
        t.weight += c * e.sums.weight;
        hemi = hemi.max(e.hemi_err);
    }
    if !any {
        return ErrorSummary::default();
    }
    ErrorSummary {
        rel_rms: t.rel(),
        log_rms: t.log(),
        hemi_err: hemi,
    }
}

/// Truth error of `model` against `truth` for every incident direction and every component
/// of `components` whose source is on that direction's side, on an `n x n` grid per
/// hemisphere. Directions at theta 90 and components on the other side are skipped.
pub fn truth_errors(
    truth: &dyn Bsdf,
    model: &dyn Bsdf,
    incident: &[Dir],
    components: &[Component],
    n: usize,
) -> Vec<IncidentError> {
    let n = n.max(1);
    let pairs: Vec<(Dir, Component)> = incident
        .iter()
        .filter(|d| d.z() != 0.0)
        .flat_map(|&d| {
            components
                .iter()
                .filter(move |c| c.source == d.side())
                .map(move |&c| (d, c))
        })
        .collect();
    pairs
        .par_iter()
        .map(|&(i, c)| {
            let inv = 1.0 / n as f64;
            let cell = PI * inv * inv;
            let mut s = Sums::default();
            for iy in 0..n {
                for ix in 0..n {
                    let o =
                        square_to_dir(i, c.kind, (ix as f64 + 0.5) * inv, (iy as f64 + 0.5) * inv);
                    let f = finite(truth.eval(i, o));
                    let fh = finite(model.eval(i, o));
                    // Cells are equal in projected solid angle: weight 1 per cell for the
                    // RMS sums (as metrics.rs), and pi/n^2 for the hemispherical sum.
                    s.sq_err += (fh - f) * (fh - f);
                    s.sq_ref += f * f;
                    let l = ((fh.max(0.0) + LOG_EPS) / (f.max(0.0) + LOG_EPS)).log10();
                    s.sq_log += l * l;
                    s.weight += 1.0;
                    s.hemi_diff += cell * (fh - f);
                }
            }
            IncidentError::from_sums(i, c, ErrorKind::Truth, s)
        })
        .collect()
}

/// A non-finite model value counts as 0 (a broken cell shows as a large error, not a NaN
/// that poisons every sum).
fn finite(v: f64) -> f64 {
    if v.is_finite() {
        v
    } else {
        0.0
    }
}

/// Calls `f(sample, weight, |cos θout|)` for the samples `idx` of `set` (all when `None`)
/// that count in an error sum: a finite, non-negative solid-angle weight in `w`, a finite
/// value, and `|cos θout|` at least `min_cos`.
pub fn for_each_usable(
    set: &IncidentSet,
    w: &[f64],
    idx: Option<&[usize]>,
    min_cos: f64,
    mut f: impl FnMut(&Sample, f64, f64),
) {
    let mut add = |j: usize| {
        let (Some(x), Some(&wj)) = (set.samples.get(j), w.get(j)) else {
            return;
        };
        let c = x.outgoing.z().abs();
        if !(wj.is_finite() && wj >= 0.0 && x.value.is_finite()) || c < min_cos {
            return;
        }
        f(x, wj, c);
    };
    match idx {
        Some(list) => list.iter().for_each(|&j| add(j)),
        None => (0..set.samples.len()).for_each(&mut add),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::{Angles, Hemisphere, Side};

    // A constant test model, as `fit::metrics`'s tests have one: each test module keeps its
    // own fixture rather than the library exporting a test-only model.
    struct Constant(f64);
    impl Bsdf for Constant {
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

    #[test]
    fn constant_scale_gives_known_numbers() {
        let inc = [Angles::new(0.0, 0.0).dir(), Angles::new(40.0, 10.0).dir()];
        let comps = [Component::new(Side::Front, Hemisphere::Transmission)];
        let e = truth_errors(&Constant(0.2), &Constant(0.22), &inc, &comps, 8);
        assert_eq!(e.len(), 2);
        let s = summarise(&e);
        assert!((s.rel_rms - 0.1).abs() < 1e-12, "{s:?}");
        assert!((s.hemi_err - 0.02 * PI).abs() < 1e-12, "{s:?}");
        let l = ((0.22 + LOG_EPS) / (0.2 + LOG_EPS)).log10();
        assert!((s.log_rms - l).abs() < 1e-12);
        // Back components are skipped for front incidence.
        let back = [Component::new(Side::Back, Hemisphere::Reflection)];
        assert!(truth_errors(&Constant(0.2), &Constant(0.2), &inc, &back, 4).is_empty());
    }
}
