//! A checkBSDF-style health report for any [`Bsdf`]: energy (the largest hemispherical
//! reflectance, transmittance and their sum over incident directions) and reciprocity error.
//!
//! Sampling follows what reproduces RADIANCE's own `checkBSDF` figures on its saw-tooth test
//! file (max. reflectance 69.9%, reciprocity error avg 5.6%, max 99.4%): incident directions
//! are the Klems Full patch centres, and reciprocity compares `f(a, b)` with `f(b, a)` over all
//! pairs of patch centres, the error of a pair being `|f(a,b) − f(b,a)| / max(f(a,b), f(b,a))`
//! (pairs where both are 0 are skipped). A passive material has every total ≤ 1.

use super::geom::{Angles, Component, Dir, Hemisphere, Side};
use super::klems::KlemsBasis;
use super::Bsdf;
use rayon::prelude::*;
use serde::Serialize;
use std::fmt;

/// Reciprocity error statistics, in percent.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Reciprocity {
    pub min_pct: f64,
    pub avg_pct: f64,
    pub max_pct: f64,
    /// Pairs compared (pairs where both values are 0 are not counted).
    pub pairs: usize,
}

/// Energy of one component.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ComponentEnergy {
    pub component: Component,
    /// Largest hemispherical value over the incident directions (fraction, 1 = 100%).
    pub max: f64,
    /// The incident direction where it occurs.
    pub at: Angles,
}

/// Energy for a source on one side: the largest R + T.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SideEnergy {
    pub source: Side,
    pub max_total: f64,
    pub at: Angles,
}

/// The whole report.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HealthReport {
    pub components: Vec<ComponentEnergy>,
    pub sides: Vec<SideEnergy>,
    /// Reflection with the source on the front (+Z) side, `None` without data there.
    pub reflection_front: Option<Reciprocity>,
    pub reflection_back: Option<Reciprocity>,
    /// Front→back against back→front transmission.
    pub transmission: Option<Reciprocity>,
}

impl HealthReport {
    /// True when no total exceeds 1 by more than `tol`.
    pub fn conserves_energy(&self, tol: f64) -> bool {
        self.sides.iter().all(|s| s.max_total <= 1.0 + tol)
    }
}

fn reciprocity(model: &dyn Bsdf, a: &[Dir], b: &[Dir]) -> Option<Reciprocity> {
    let rows: Vec<(f64, f64, f64, usize)> = a
        .par_iter()
        .map(|&x| {
            let mut acc = (f64::INFINITY, 0.0, 0.0, 0usize);
            for &y in b {
                let u = model.eval(x, y);
                let v = model.eval(y, x);
                let m = u.abs().max(v.abs());
                if m <= 0.0 || !m.is_finite() {
                    continue;
                }
                let e = (u - v).abs() / m;
                acc.0 = acc.0.min(e);
                acc.1 += e;
                acc.2 = f64::max(acc.2, e);
                acc.3 += 1;
            }
            acc
        })
        .collect();
    let (mut mn, mut sum, mut mx, mut n) = (f64::INFINITY, 0.0, 0.0f64, 0usize);
    for (a, s, b, c) in rows {
        mn = mn.min(a);
        sum += s;
        mx = mx.max(b);
        n += c;
    }
    (n > 0).then(|| Reciprocity {
        min_pct: 100.0 * mn,
        avg_pct: 100.0 * sum / n as f64,
        max_pct: 100.0 * mx,
        pairs: n,
    })
}

/// Computes the report. Cost: 4 × 145 hemispherical integrals and 3 × 145² pairs of
/// evaluations.
pub fn health(model: &dyn Bsdf) -> HealthReport {
    let basis = KlemsBasis::full();
    let n = basis.len();
    let incident =
        |side: Side| -> Vec<Dir> { (0..n).map(|k| basis.incident_centre(k, side)).collect() };
    let present = model.components();
    let mut components = Vec::new();
    let mut sides = Vec::new();
    for side in [Side::Front, Side::Back] {
        let dirs = incident(side);
        let rt: Vec<(f64, f64)> = dirs
            .par_iter()
            .map(|&i| {
                (
                    model.hemispherical(i, Hemisphere::Reflection),
                    model.hemispherical(i, Hemisphere::Transmission),
                )
            })
            .collect();
        let argmax = |f: &dyn Fn(&(f64, f64)) -> f64| {
            let mut best = (f64::NEG_INFINITY, 0usize);
            for (k, v) in rt.iter().enumerate() {
                let x = f(v);
                if x > best.0 {
                    best = (x, k);
                }
            }
            best
        };
        for (kind, pick) in [
            (
                Hemisphere::Reflection,
                &(|v: &(f64, f64)| v.0) as &dyn Fn(&(f64, f64)) -> f64,
            ),
            (Hemisphere::Transmission, &|v: &(f64, f64)| v.1),
        ] {
            let c = Component::new(side, kind);
            let (max, k) = argmax(pick);
            if present.contains(&c) || max > 0.0 {
                components.push(ComponentEnergy {
                    component: c,
                    max,
                    at: dirs[k].angles(),
                });
            }
        }
        let (max_total, k) = argmax(&|v| v.0 + v.1);
        sides.push(SideEnergy {
            source: side,
            max_total,
            at: dirs[k].angles(),
        });
    }
    // Reciprocity pairs: outgoing directions are the patch centres on the detector side.
    let out = |side: Side| -> Vec<Dir> { (0..n).map(|k| basis.outgoing_centre(k, side)).collect() };
    let (front, back) = (out(Side::Front), out(Side::Back));
    HealthReport {
        components,
        sides,
        reflection_front: reciprocity(model, &front, &front),
        reflection_back: reciprocity(model, &back, &back),
        transmission: reciprocity(model, &front, &back),
    }
}

impl fmt::Display for HealthReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "Component\t\t\tMax. hemispherical\tat incident")?;
        for c in &self.components {
            writeln!(
                f,
                "{:<24}\t{:6.1}%\t\t{}",
                c.component.name(),
                100.0 * c.max,
                c.at
            )?;
        }
        for s in &self.sides {
            writeln!(
                f,
                "source {:<5} R+T\t\t{:6.1}%\t\t{}",
                s.source.as_str(),
                100.0 * s.max_total,
                s.at
            )?;
        }
        writeln!(f, "Reciprocity error (min avg max %)")?;
        for (name, r) in [
            ("front reflection", self.reflection_front),
            ("back reflection", self.reflection_back),
            ("transmission", self.transmission),
        ] {
            match r {
                Some(r) => writeln!(
                    f,
                    "{name:<24}\t{:5.1}\t{:5.1}\t{:5.1}",
                    r.min_pct, r.avg_pct, r.max_pct
                )?,
                None => writeln!(f, "{name:<24}\t(no data)")?,
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// Lambertian reflection on both sides plus a non-reciprocal transmission.
    struct Toy;
    impl Bsdf for Toy {
        fn eval(&self, i: Dir, o: Dir) -> f64 {
            match Hemisphere::of(i, o) {
                Hemisphere::Reflection => 0.6 / PI,
                // Depends on the incident angle only: not reciprocal.
                Hemisphere::Transmission => 0.2 / PI * (1.0 + i.z().abs()),
            }
        }
        fn components(&self) -> Vec<Component> {
            Component::ALL.to_vec()
        }
        fn describe(&self) -> String {
            "toy".into()
        }
    }

    #[test]
    fn energy_and_reciprocity_of_a_toy() {
        let r = health(&Toy);
        let rf = r
            .components
            .iter()
            .find(|c| c.component == Component::new(Side::Front, Hemisphere::Reflection))
            .unwrap();
        assert!((rf.max - 0.6).abs() < 1e-9);
        // R + T peaks at normal incidence: 0.6 + 0.4.
        assert!(
            r.sides.iter().all(|s| (s.max_total - 1.0).abs() < 0.01),
            "{r}"
        );
        assert!(r.conserves_energy(0.02));
        let rr = r.reflection_front.unwrap();
        assert!(rr.max_pct < 1e-9);
        let t = r.transmission.unwrap();
        assert!(t.max_pct > 10.0 && t.min_pct < 1e-9, "{t:?}");
        let text = r.to_string();
        assert!(text.contains("Reciprocity"));
    }
}
