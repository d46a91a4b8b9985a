//! Shared by the raw-export tests: synthetic pgII Mountain exports (`#format: theta phi [uA]`)
//! of a known material, measured with a known beam signal and detector aperture, with a
//! detector noise floor, a relative noise term, negative values, a sample-holder gap and
//! Mountain's header keys.
#![allow(dead_code)]

use goniod::bsdf::walter::{WalterModel, WalterParams};
use goniod::bsdf::{Angles, Bsdf, Dir};
use goniod::formats::material::Material;
use std::f64::consts::PI;
use std::io::Write;
use std::path::{Path, PathBuf};

/// SplitMix64 with a Box-Muller normal (`unit`, `normal`).
pub use goniod::rng::SplitMix64 as Rng;

/// The detector's signal for the whole beam (µA) and its aperture (sr) of every synthetic
/// export: DSF = raw / (BEAM_UA * APERTURE_SR).
pub const BEAM_UA: f64 = 1500.0;
pub const APERTURE_SR: f64 = 1.2e-4;

/// How an export is sampled and how noisy it is.
#[derive(Clone, Copy, Debug)]
pub struct Sampling {
    /// Degrees between detector paths (constant theta rings).
    pub ring_deg: f64,
    /// Degrees of arc between samples along a path.
    pub along_deg: f64,
    /// Largest outgoing theta, degrees (the pgII goes close to the horizon).
    pub max_theta: f64,
    /// Dense add-on raster around the specular direction: (half width, step), degrees.
    pub peak_patch: Option<(f64, f64)>,
    /// Detector noise floor, µA.
    pub floor_ua: f64,
    /// Relative noise (lamp, range switching).
    pub relative: f64,
}

impl Sampling {
    /// Small files for CLI round trips.
    pub fn coarse() -> Sampling {
        Sampling {
            ring_deg: 4.0,
            along_deg: 1.5,
            max_theta: 88.0,
            peak_patch: Some((4.0, 0.5)),
            floor_ua: 2e-4,
            relative: 0.01,
        }
    }
}

/// What a written export holds.
#[derive(Clone, Debug, Default)]
pub struct Written {
    pub path: PathBuf,
    pub points: usize,
    pub negative: usize,
    /// Largest |raw / (beam x aperture)| / cos theta beyond 85 degrees over the largest true
    /// BSDF: how far grazing noise exceeds the real peak after the cos division.
    pub grazing_over_peak: f64,
}

/// Outgoing directions in file coordinates (`#upphi 0`: RADIANCE phi = file phi + 90):
/// rings of constant theta with jitter, a sample-holder gap, and an add-on raster around the
/// specular direction of `incident_theta` (file phi 180).
pub fn pgii_angles(s: &Sampling, incident_theta: f64, rng: &mut Rng) -> Vec<Angles> {
    let mut v = Vec::new();
    let mut theta = 0.5 * s.ring_deg;
    while theta <= s.max_theta {
        let n = ((360.0 * theta.to_radians().sin()) / s.along_deg)
            .round()
            .max(6.0) as usize;
        let phase = 360.0 * rng.unit();
        for k in 0..n {
            let t = (theta + 0.02 * (2.0 * rng.unit() - 1.0)).min(89.9);
            let p = (phase + 360.0 * k as f64 / n as f64) % 360.0;
            // Sample holder: nothing beyond 60 degrees for file phi in [80, 100).
            if t > 60.0 && (80.0..100.0).contains(&p) {
                continue;
            }
            v.push(Angles::new(t, p));
        }
        theta += s.ring_deg;
    }
    if let Some((half, step)) = s.peak_patch {
        let m = (2.0 * half / step).round() as usize;
        for a in 0..=m {
            for b in 0..=m {
                let t = incident_theta - half + step * a as f64;
                let p = 180.0 - half + step * b as f64;
                if t > 0.2 && t < s.max_theta {
                    v.push(Angles::new(t, p));
                }
            }
        }
    }
    v
}

/// RADIANCE direction of file angles with `#upphi 0`.
pub fn radiance_dir(a: Angles) -> Dir {
    Angles::new(a.theta, a.phi + 90.0).dir()
}

/// Writes a raw Mountain export of `material` at incidence (`incident_theta`, file phi 0).
/// `declared` overrides `#datapoints_in_file` (a truncated copy keeps the original count).
pub fn write_raw(
    dir: &Path,
    name: &str,
    material: &dyn Bsdf,
    incident_theta: f64,
    s: &Sampling,
    seed: u64,
    declared: Option<usize>,
) -> Written {
    let mut rng = Rng(seed);
    let angles = pgii_angles(s, incident_theta, &mut rng);
    let i = radiance_dir(Angles::new(incident_theta, 0.0));
    let path = dir.join(name);
    let mut f = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    let mut lines = String::new();
    let (mut negative, mut front_integral) = (0usize, 0.0);
    let (mut peak, mut grazing) = (0.0f64, 0.0f64);
    let k = BEAM_UA * APERTURE_SR;
    for a in &angles {
        let o = radiance_dir(*a);
        let f_true = material.eval(i, o);
        let dsf = f_true * o.z();
        let signal = k * dsf;
        let sd = (s.floor_ua * s.floor_ua + (s.relative * signal).powi(2)).sqrt();
        let raw = signal + sd * rng.normal();
        if raw < 0.0 {
            negative += 1;
        }
        peak = peak.max(f_true);
        if a.theta > 85.0 {
            grazing = grazing.max((raw / k / o.z()).abs());
        }
        front_integral += raw;
        lines.push_str(&format!("{:.3}\t{:.3}\t{:.6e}\n", a.theta, a.phi, raw));
    }
    write!(
        f,
        "#sample_name\t\"glossy paper (synthetic)\"\n#measured_at\t\"2026-12-18 10:00:00\"\n\
         #lamp\t\"HMI 575 W\"\n#detector\t\"Si photodiode, autorange\"\n#format: theta phi [uA]\n\
         #intheta\t{incident_theta}\n#inphi\t0\n#upphi\t0\n#integrated_value\t{:.6}\n\
         #front_integral\t{:.6}\n#datapoints_in_file\t{}\n",
        front_integral,
        front_integral * 2.0 * PI / angles.len() as f64,
        declared.unwrap_or(angles.len())
    )
    .unwrap();
    f.write_all(lines.as_bytes()).unwrap();
    f.flush().unwrap();
    Written {
        path,
        points: angles.len(),
        negative,
        grazing_over_peak: grazing / peak.max(1e-300),
    }
}

/// A glossy paper the Walter model represents: diffuse base and one GGX lobe.
pub fn walter_paper() -> WalterModel {
    WalterModel {
        front: Some(WalterParams {
            kd: 0.55,
            ksr: 1.0,
            f0r: 0.06,
            alpha_r: 0.12,
            kst: 0.0,
            eta_i: 1.0,
            eta_o: 1.5,
            f0t: 0.04,
            alpha_t: 0.1,
        }),
        back: None,
    }
}

/// A coated paper the Walter model cannot represent: a sharp coating lobe on a broad sheen
/// lobe on a diffuse base (two roughnesses; Walter has one).
pub fn two_lobe_paper() -> Material {
    let lobe = |kd: f64, ksr: f64, alpha_r: f64| {
        Material::Walter(WalterModel {
            front: Some(WalterParams {
                kd,
                ksr,
                f0r: 0.06,
                alpha_r,
                kst: 0.0,
                eta_i: 1.0,
                eta_o: 1.5,
                f0t: 0.04,
                alpha_t: 0.1,
            }),
            back: None,
        })
    };
    Material::Sum(vec![
        (1.0, lobe(0.45, 0.6, 0.05)),
        (1.0, lobe(0.0, 3.0, 0.45)),
    ])
}

/// A Lambertian reflector of reflectance `rho` (the reference standard).
pub fn lambertian(rho: f64) -> WalterModel {
    WalterModel {
        front: Some(WalterParams {
            kd: rho,
            ksr: 0.0,
            f0r: 0.0,
            alpha_r: 0.1,
            kst: 0.0,
            eta_i: 1.0,
            eta_o: 1.5,
            f0t: 0.0,
            alpha_t: 0.1,
        }),
        back: None,
    }
}

/// The `goniod` binary.
pub fn goniod() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_goniod"))
}

/// Runs goniod; returns (success, stdout, stderr).
pub fn run(args: &[&str]) -> (bool, String, String) {
    let out = std::process::Command::new(goniod())
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Runs goniod and insists it succeeds; returns stdout + stderr.
pub fn ok(args: &[&str]) -> String {
    let (okay, out, err) = run(args);
    assert!(okay, "goniod {args:?} failed:\n{out}\n{err}");
    out + &err
}
