//! pgII-like synthetic scans of any [`Bsdf`], for recovery tests and benchmarks (pure).
//!
//! The sampling mimics the instrument (REFERENCE §6): detector paths on rings of constant
//! outgoing theta `path_spacing` apart, samples `along` apart on each ring, an optional denser
//! square patch around the reflection and transmission peaks, a blind zone where the head
//! shadows the beam (around the retro direction), and multiplicative Gaussian noise from a
//! counter-based generator (so a value depends only on the seed and its index, not on thread
//! scheduling). Each sample's solid angle is known exactly from the construction (ring samples
//! inside a patch are dropped, so the two never double-count); the weights come back with the
//! sets.

use crate::bsdf::measured::{IncidentSet, Sample};
use crate::bsdf::{Bsdf, Component, Dir, Hemisphere};
use glam::DVec3;
use std::f64::consts::PI;

/// How a synthetic scan samples each incident direction.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanPlan {
    /// Incident directions (toward the source).
    pub incident: Vec<Dir>,
    /// Which hemispheres to measure for every incident direction.
    pub hemispheres: Vec<Hemisphere>,
    /// Spacing of detector paths (rings of constant theta), degrees.
    pub path_spacing_deg: f64,
    /// Spacing of samples along a path, degrees.
    pub along_deg: f64,
    /// Dense patch around the peaks: `(half width, step)` in degrees.
    pub peak_patch: Option<(f64, f64)>,
    /// The refractive index ratio that places the transmission patch (Snell); 1 = undeviated.
    pub patch_eta: f64,
    /// No samples within this angle of the incident direction (the head shadows the beam).
    pub blind_deg: f64,
    /// Largest outgoing theta on either side, degrees.
    pub max_theta_deg: f64,
    /// Relative standard deviation of multiplicative noise (0.03 = 3%).
    pub noise: f64,
    pub seed: u64,
}

impl Default for ScanPlan {
    fn default() -> Self {
        ScanPlan {
            incident: Vec::new(),
            hemispheres: vec![Hemisphere::Reflection, Hemisphere::Transmission],
            path_spacing_deg: 3.0,
            along_deg: 0.2,
            peak_patch: Some((3.0, 0.1)),
            patch_eta: 1.5,
            blind_deg: 3.0,
            max_theta_deg: 88.0,
            noise: 0.0,
            seed: 1,
        }
    }
}

/// A synthetic scan: one set per incident direction and hemisphere, with solid-angle weights.
#[derive(Clone, Debug)]
pub struct SynthScan {
    pub sets: Vec<IncidentSet>,
    pub weights: Vec<Vec<f64>>,
}

impl SynthScan {
    pub fn samples(&self) -> usize {
        self.sets.iter().map(|s| s.samples.len()).sum()
    }
}

/// SplitMix64's step ([`crate::rng::splitmix64`]): `mix(seed ^ f(index))` is a good 64-bit hash.
pub use crate::rng::splitmix64 as mix;

/// A uniform number in (0, 1) determined by `seed` and the counters `a`, `b`.
pub fn uniform(seed: u64, a: u64, b: u64) -> f64 {
    let h = mix(seed ^ mix(a.wrapping_mul(0x1000_0000_01B3) ^ mix(b)));
    crate::rng::unit_open(h)
}

/// A standard normal number determined by `seed` and the counters (Box–Muller).
pub fn normal(seed: u64, a: u64, b: u64) -> f64 {
    let u1 = uniform(seed, a, 2 * b);
    let u2 = uniform(seed, a, 2 * b + 1);
    (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
}

/// The refracted direction of light from `incident` through an interface of ratio `eta`
/// (`eta = 1`: straight through), pointing away from the surface on the other side.
pub fn refracted(incident: Dir, eta: f64) -> Dir {
    let i = incident.vec();
    let s = incident.side().sign();
    // Tangential component shrinks by 1/eta; the normal component fills the unit length.
    let t = DVec3::new(-i.x, -i.y, 0.0) / eta.max(1e-9);
    let tz = (1.0 - t.length_squared()).max(0.0).sqrt();
    Dir::from_xyz(t.x, t.y, -s * tz).unwrap_or(incident.reversed())
}

fn tangent_frame(c: DVec3) -> (DVec3, DVec3) {
    let a = if c.z.abs() < 0.9 { DVec3::Z } else { DVec3::X };
    let e1 = a.cross(c).normalize();
    (e1, c.cross(e1))
}

/// Samples `bsdf` according to `plan`. Kept whole: the loops over incidences, hemispheres
/// and rings share the peak patch's frame and the running set index that seeds each set's
/// noise.
pub fn scan(bsdf: &dyn Bsdf, plan: &ScanPlan) -> SynthScan {
    let mut sets = Vec::new();
    let mut weights = Vec::new();
    let spacing = plan.path_spacing_deg.to_radians();
    let along = plan.along_deg.to_radians();
    let max_t = plan.max_theta_deg.to_radians();
    let blind = plan.blind_deg.to_radians();
    let mut set_index = 0u64;
    for &inc in &plan.incident {
        for &kind in &plan.hemispheres {
            let up = inc.side().sign()
                * match kind {
                    Hemisphere::Reflection => 1.0,
                    Hemisphere::Transmission => -1.0,
                };
            let peak = match kind {
                Hemisphere::Reflection => inc.mirrored(),
                Hemisphere::Transmission => refracted(inc, plan.patch_eta),
            };
            let patch = plan
                .peak_patch
                .map(|(hw, st)| (hw.to_radians(), st.to_radians()));
            let in_patch = |o: Dir| match patch {
                Some((hw, _)) => {
                    let (e1, e2) = tangent_frame(peak.vec());
                    let d = o.vec() - peak.vec();
                    d.dot(e1).abs() < hw && d.dot(e2).abs() < hw && o.vec().dot(peak.vec()) > 0.0
                }
                None => false,
            };
            let mut dirs: Vec<(Dir, f64)> = Vec::new();
            let keep = |o: Dir| o.z().abs() >= max_t.cos() && o.angle_to(inc) >= blind;
            // Rings of constant theta about the hemisphere's own pole.
            let rings = (max_t / spacing + 1e-9).floor() as usize;
            for k in 0..rings {
                let th = (k as f64 + 0.5) * spacing;
                let n = ((2.0 * PI * th.sin() / along).round() as usize).max(1);
                let dphi = 2.0 * PI / n as f64;
                let offset = uniform(plan.seed, 7_000 + k as u64, set_index);
                for j in 0..n {
                    let ph = (j as f64 + offset) * dphi;
                    let Some(o) =
                        Dir::from_xyz(th.sin() * ph.cos(), th.sin() * ph.sin(), up * th.cos())
                    else {
                        continue;
                    };
                    if keep(o) && !in_patch(o) {
                        dirs.push((o, spacing * th.sin() * dphi));
                    }
                }
            }
            if let Some((hw, st)) = patch {
                let (e1, e2) = tangent_frame(peak.vec());
                let m = (hw / st).floor() as i64;
                for a in -m..m {
                    for b in -m..m {
                        let x = (a as f64 + 0.5) * st;
                        let y = (b as f64 + 0.5) * st;
                        let v = peak.vec() + x * e1 + y * e2;
                        let Some(o) = Dir::new(v) else { continue };
                        // Same side as the hemisphere, and the tangent-plane cell's area on the
                        // sphere (projected by the cube of the cosine to the centre).
                        if o.z() * up > 0.0 && keep(o) {
                            let c = o.vec().dot(peak.vec());
                            dirs.push((o, st * st * c * c * c));
                        }
                    }
                }
            }
            let mut samples = Vec::with_capacity(dirs.len());
            let mut w = Vec::with_capacity(dirs.len());
            for (k, (o, sa)) in dirs.into_iter().enumerate() {
                let f = bsdf.eval(inc, o);
                let noise = if plan.noise > 0.0 {
                    1.0 + plan.noise * normal(plan.seed, set_index, k as u64)
                } else {
                    1.0
                };
                samples.push(Sample {
                    outgoing: o,
                    value: f * noise,
                });
                w.push(sa);
            }
            sets.push(IncidentSet {
                incident: inc,
                component: Component::new(inc.side(), kind),
                samples,
                label: Some("synthetic".into()),
            });
            weights.push(w);
            set_index += 1;
        }
    }
    SynthScan { sets, weights }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::Angles;

    struct Const;
    impl Bsdf for Const {
        fn eval(&self, _: Dir, _: Dir) -> f64 {
            1.0
        }
        fn components(&self) -> Vec<Component> {
            Component::ALL.to_vec()
        }
        fn describe(&self) -> String {
            "1".into()
        }
    }

    #[test]
    fn weights_cover_the_hemisphere() {
        let plan = ScanPlan {
            incident: vec![Angles::new(30.0, 0.0).dir()],
            hemispheres: vec![Hemisphere::Transmission],
            along_deg: 0.5,
            max_theta_deg: 90.0,
            blind_deg: 0.0,
            ..ScanPlan::default()
        };
        let s = scan(&Const, &plan);
        let total: f64 = s.weights[0].iter().sum();
        assert!((total - 2.0 * PI).abs() < 0.01 * 2.0 * PI, "{total}");
        assert!(s.sets[0].samples.iter().all(|x| x.outgoing.z() < 0.0));
    }

    #[test]
    fn noise_is_deterministic_and_about_the_right_size() {
        let plan = ScanPlan {
            incident: vec![Angles::new(20.0, 0.0).dir()],
            hemispheres: vec![Hemisphere::Reflection],
            along_deg: 1.0,
            noise: 0.03,
            ..ScanPlan::default()
        };
        let a = scan(&Const, &plan);
        let b = scan(&Const, &plan);
        assert_eq!(a.sets, b.sets);
        let v: Vec<f64> = a.sets[0].samples.iter().map(|s| s.value - 1.0).collect();
        let sd = (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
        assert!((sd - 0.03).abs() < 0.003, "{sd}");
    }

    #[test]
    fn refraction_follows_snell() {
        let i = Angles::new(60.0, 0.0).dir();
        let t = refracted(i, 1.5);
        let st = (180.0 - t.angles().theta).to_radians().sin();
        assert!((st - 60f64.to_radians().sin() / 1.5).abs() < 1e-12);
        assert!(t.z() < 0.0 && t.x() < 0.0);
    }
}
