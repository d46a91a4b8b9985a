//! pgII-like synthetic scans from an analytic BSDF, for tests and benchmarks (pure).
//!
//! The pgII detector sweeps paths about 3 degrees apart and samples about every 0.2 degrees
//! along them, adds a dense patch around the peak, and cannot see around retro-reflection
//! (REFERENCE §6). [`ScanPlan`] reproduces that: rings of constant outgoing theta
//! `path_spacing_deg` apart, sampled every `step_deg` of arc, an optional dense square patch
//! around a given direction, an optional blind cone around the retro direction and an optional
//! hole. Noise is seeded and counter-based (a hash of seed and sample index), so a scan is
//! reproducible and independent of thread scheduling; it is multiplicative (relative) plus a
//! small additive part that makes some values negative, as real detectors do.

use crate::bsdf::geom::{Angles, Component, Dir, Hemisphere};
use crate::bsdf::measured::{IncidentSet, Sample};
use crate::bsdf::Bsdf;
use glam::DVec3;

/// How a synthetic scan samples the outgoing hemisphere.
#[derive(Clone, Debug)]
pub struct ScanPlan {
    /// Degrees between detector paths (rings of constant outgoing theta).
    pub path_spacing_deg: f64,
    /// Degrees of arc between samples along a path.
    pub step_deg: f64,
    /// Largest outgoing theta sampled (from the detector side's normal), degrees.
    pub max_theta_deg: f64,
    /// Dense square patch `(centre, half-width degrees, step degrees)`.
    pub patch: Option<(Dir, f64, f64)>,
    /// Half-angle of the blind cone around the retro-reflection direction, degrees.
    pub blind_deg: f64,
    /// A hole `(centre, radius degrees)` with no samples.
    pub hole: Option<(Dir, f64)>,
    /// Relative (multiplicative) noise, standard deviation.
    pub noise: f64,
    /// Additive noise, standard deviation in BSDF units (makes small values negative).
    pub additive_noise: f64,
    pub seed: u64,
}

impl Default for ScanPlan {
    fn default() -> Self {
        ScanPlan {
            path_spacing_deg: 3.0,
            step_deg: 0.2,
            max_theta_deg: 85.0,
            patch: None,
            blind_deg: 0.0,
            hole: None,
            noise: 0.0,
            additive_noise: 0.0,
            seed: 1,
        }
    }
}

use crate::rng::splitmix64 as splitmix;

/// A standard normal deviate from a counter (Box-Muller on two hashed uniforms).
pub fn gauss(seed: u64, counter: u64) -> f64 {
    let h1 = splitmix(seed ^ splitmix(counter.wrapping_mul(2)));
    let h2 = splitmix(seed ^ splitmix(counter.wrapping_mul(2) + 1));
    let u1 = ((h1 >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let u2 = (h2 >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The outgoing directions of a scan plan in the detector hemisphere of `component`.
pub fn directions(plan: &ScanPlan, incident: Dir, component: Component) -> Vec<Dir> {
    let zsign = component.detector().sign();
    let mut out = Vec::new();
    let retro = incident;
    let keep = |d: Dir| {
        if plan.blind_deg > 0.0 && d.angle_to(retro).to_degrees() < plan.blind_deg {
            return false;
        }
        if let Some((c, r)) = plan.hole {
            if d.angle_to(c).to_degrees() < r {
                return false;
            }
        }
        true
    };
    let mut theta = plan.path_spacing_deg / 2.0;
    while theta <= plan.max_theta_deg {
        let circ = 360.0 * theta.to_radians().sin();
        let n = ((circ / plan.step_deg).ceil() as usize).max(8);
        for k in 0..n {
            let phi = 360.0 * k as f64 / n as f64;
            let a = Angles::new(theta, phi).dir();
            let d = Dir::from_unit(DVec3::new(a.x(), a.y(), zsign * a.z()));
            if keep(d) {
                out.push(d);
            }
        }
        theta += plan.path_spacing_deg;
    }
    if let Some((c, half, step)) = plan.patch {
        let cv = c.vec();
        let helper = if cv.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
        let e1 = cv.cross(helper).normalize();
        let e2 = cv.cross(e1);
        let n = (half / step).round() as i64;
        for i in -n..=n {
            for j in -n..=n {
                let (u, v) = (
                    (i as f64 * step).to_radians(),
                    (j as f64 * step).to_radians(),
                );
                if let Some(d) = Dir::new(cv + u.tan() * e1 + v.tan() * e2) {
                    let max_z = plan.max_theta_deg.to_radians().cos();
                    if d.z() * zsign >= max_z && keep(d) {
                        out.push(d);
                    }
                }
            }
        }
    }
    out
}

/// A synthetic scan of `truth` at `incident` in `component`.
pub fn scan(truth: &dyn Bsdf, incident: Dir, component: Component, plan: &ScanPlan) -> IncidentSet {
    let dirs = directions(plan, incident, component);
    let seed = splitmix(
        plan.seed
            ^ incident.x().to_bits().rotate_left(7)
            ^ incident.y().to_bits().rotate_left(19)
            ^ incident.z().to_bits(),
    );
    let samples = dirs
        .iter()
        .enumerate()
        .map(|(k, &o)| {
            let f = truth.eval(incident, o);
            let mut v = f * (1.0 + plan.noise * gauss(seed, k as u64));
            v += plan.additive_noise * gauss(seed ^ 0xA5A5, k as u64);
            Sample {
                outgoing: o,
                value: v,
            }
        })
        .collect();
    IncidentSet {
        incident,
        component,
        samples,
        label: Some("synthetic".into()),
    }
}

/// An analytic BSDF with a Gaussian peak for tests: `kd / pi + peak * exp(-g^2 / (2 s^2))`,
/// where `g` is the angle to the mirror direction (reflection) or, in transmission, to a
/// direction redirected from the undeviated one by `redirect_deg` toward +X, and the peak is
/// elongated: sigma `sigma_deg` across and `sigma_deg * elongation` along the redirect.
#[derive(Clone, Copy, Debug)]
pub struct PeakBsdf {
    pub kd: f64,
    pub peak: f64,
    pub sigma_deg: f64,
    pub elongation: f64,
    pub kind: Hemisphere,
    pub redirect_deg: f64,
}

impl PeakBsdf {
    /// The peak direction for `incident`.
    pub fn peak_dir(&self, incident: Dir) -> Dir {
        let base = match self.kind {
            Hemisphere::Reflection => incident.mirrored(),
            Hemisphere::Transmission => incident.reversed(),
        };
        if self.redirect_deg == 0.0 {
            return base;
        }
        // Tilt toward +X (on the sphere, about the Y axis).
        let a = self.redirect_deg.to_radians() * base.z().signum();
        let v = base.vec();
        let (s, c) = a.sin_cos();
        Dir::new(DVec3::new(c * v.x + s * v.z, v.y, -s * v.x + c * v.z)).unwrap_or(base)
    }
}

impl Bsdf for PeakBsdf {
    fn eval(&self, incident: Dir, outgoing: Dir) -> f64 {
        if Hemisphere::of(incident, outgoing) != self.kind {
            return 0.0;
        }
        let p = self.peak_dir(incident).vec();
        let o = outgoing.vec();
        let helper = if p.y.abs() < 0.9 { DVec3::Y } else { DVec3::X };
        let e_across = p.cross(helper).normalize();
        let e_along = p.cross(e_across);
        let c = p.dot(o).max(1e-9);
        let (u, v) = (o.dot(e_across) / c, o.dot(e_along) / c);
        let s = self.sigma_deg.to_radians();
        let sa = s * self.elongation;
        let g = (u.atan() / s).powi(2) + (v.atan() / sa).powi(2);
        let diffuse = match self.kind {
            Hemisphere::Reflection => self.kd / std::f64::consts::PI,
            Hemisphere::Transmission => self.kd / std::f64::consts::PI,
        };
        diffuse + self.peak * (-0.5 * g).exp()
    }
    fn components(&self) -> Vec<Component> {
        vec![
            Component::new(crate::bsdf::Side::Front, self.kind),
            Component::new(crate::bsdf::Side::Back, self.kind),
        ]
    }
    fn describe(&self) -> String {
        format!("synthetic Gaussian peak {self:?}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::geom::Side;

    #[test]
    fn scan_is_reproducible_and_on_the_right_side() {
        let truth = PeakBsdf {
            kd: 0.2,
            peak: 5.0,
            sigma_deg: 5.0,
            elongation: 1.0,
            kind: Hemisphere::Transmission,
            redirect_deg: 0.0,
        };
        let plan = ScanPlan {
            step_deg: 1.0,
            noise: 0.03,
            blind_deg: 3.0,
            ..Default::default()
        };
        let inc = Angles::new(30.0, 0.0).dir();
        let c = Component::new(Side::Front, Hemisphere::Transmission);
        let a = scan(&truth, inc, c, &plan);
        let b = scan(&truth, inc, c, &plan);
        assert_eq!(a, b);
        assert!(a.samples.iter().all(|s| s.outgoing.z() < 0.0));
        assert!(a.samples.len() > 1000);
    }
}
