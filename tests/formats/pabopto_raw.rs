//! Raw Mountain exports (`#format: theta phi [uA]`): a synthetic Lambertian sample measured on
//! pgII-like irregular paths, with a known `#front_integral`, a sample-holder gap, a dense
//! add-on patch around the specular direction, negative detector noise and a wrong
//! `#datapoints_in_file`. Used as a reference standard of known reflectance, its integral with
//! the solid-angle weights must recover the calibration scale within 1%.

use goniod::bsdf::geom::{Angles, Component, Hemisphere, Side};
use goniod::bsdf::solid_angle::solid_angle_weights;
use goniod::formats::pabopto::calibration::{calibrate, Calibration, InputPolicy};
use goniod::formats::pabopto::{read, RawHandling, ReadOptions, Warning};
use std::f64::consts::PI;
use std::io::{BufReader, Write};

/// SplitMix64 with a Box-Muller normal (`unit`, `normal`).
use goniod::rng::SplitMix64 as Rng;

const RHO: f64 = 0.61;
/// Detector current per unit DSF (unknown to the reader).
const UA_PER_DSF: f64 = 270.0;

/// Outgoing angles as the pgII would record them (file coordinates, `#upphi 0`): paths of
/// constant theta 3 degrees apart, a sample every ~0.2 degree of arc with jitter, a holder gap,
/// and a 0.1 degree add-on patch around the specular direction of a 30-degree incidence.
fn pgii_angles(rng: &mut Rng) -> Vec<Angles> {
    let mut v = Vec::new();
    let mut theta: f64 = 1.5;
    while theta < 89.0 {
        let n = ((360.0 * theta.to_radians().sin()) / 0.2).round().max(8.0) as usize;
        let phase = 360.0 * rng.unit();
        for k in 0..n {
            let t = theta + 0.05 * (2.0 * rng.unit() - 1.0);
            let p =
                (phase + 360.0 * (k as f64 + 0.25 * (2.0 * rng.unit() - 1.0)) / n as f64) % 360.0;
            // Sample holder: nothing beyond 50 degrees for phi in [80, 100).
            if t > 50.0 && (80.0..100.0).contains(&p) {
                continue;
            }
            v.push(Angles::new(t, p));
        }
        theta += 3.0;
    }
    // Specular add-on around (30, 180): a 0.1 degree raster, 6 x 6 degrees.
    for a in 0..60 {
        for b in 0..60 {
            let t = 27.0 + 0.1 * a as f64 + 0.02 * rng.unit();
            let p = 177.0 + 0.1 * b as f64;
            v.push(Angles::new(t, p));
        }
    }
    v
}

fn write_export(path: &std::path::Path, angles: &[Angles], rng: &mut Rng) -> usize {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    write!(
        f,
        "#sample_name\t\"Lambertian white (synthetic)\"\n#measured_at\t\"2024-05-01 12:00:00\"\n\
         #lamp\t\"HMI 575 W\"\n#format: theta phi [uA]\n#intheta\t30\n#inphi\t0\n#upphi\t0\n\
         #integrated_value\t123.4\n#front_integral\t{RHO}\n#datapoints_in_file\t{}\n",
        angles.len() + 17
    )
    .unwrap();
    let mut negative = 0;
    // Noise: 1% of the normal-incidence signal, so some near-horizon values go negative.
    let sigma = 0.01 * UA_PER_DSF * RHO / PI;
    for a in angles {
        let dsf = RHO / PI * a.theta.to_radians().cos();
        let raw = UA_PER_DSF * dsf + sigma * rng.normal();
        if raw < 0.0 {
            negative += 1;
        }
        writeln!(f, "{:.4}\t{:.4}\t{:.6}", a.theta, a.phi, raw).unwrap();
    }
    negative
}

#[test]
fn lambertian_raw_export_as_a_reference_standard_recovers_the_scale() {
    let mut rng = Rng(2024);
    let angles = pgii_angles(&mut rng);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("white_30.txt");
    let negative = write_export(&path, &angles, &mut rng);
    assert!(
        negative > 0,
        "the synthetic noise should give negative values"
    );

    let opts = ReadOptions {
        flip: false,
        raw: RawHandling::Uncalibrated,
    };
    let file = BufReader::new(std::fs::File::open(&path).unwrap());
    let mut p = read(file, &path.display().to_string(), &opts).unwrap();
    assert_eq!(p.set.len(), angles.len());
    assert_eq!(
        p.set.component,
        Component::new(Side::Front, Hemisphere::Reflection)
    );
    assert_eq!(p.header.negative_values, negative);
    assert!(p.warnings.contains(&Warning::DatapointsMismatch {
        declared: angles.len() as u64 + 17,
        actual: angles.len() as u64,
    }));
    // upphi 0: the written phi 0 incident direction is RADIANCE's phi 90.
    let inc = p.set.incident.angles();
    assert!((inc.theta - 30.0).abs() < 1e-9 && (inc.phi - 90.0).abs() < 1e-9);

    let c = Calibration::reference(&p, "white_30.txt", RHO).unwrap();
    let Calibration::Reference { solid_angle, .. } = c else {
        panic!("{c:?}")
    };
    let scale = c.scale();
    println!("{} samples, {negative} negative; {}", p.set.len(), c.note());
    // The calibration applied to the standard itself: its values become DSF.
    calibrate(
        &mut p,
        "white_30.txt",
        Some(&c),
        &InputPolicy {
            allow_truncated: true,
        },
    )
    .unwrap();
    // The weights cover the hemisphere, the holder gap included.
    assert!(
        (solid_angle / (2.0 * PI) - 1.0).abs() < 0.01,
        "{solid_angle}"
    );
    // The recovered calibration equals the true one within 1%: the integral is recovered.
    let rel = scale * UA_PER_DSF - 1.0;
    println!(
        "recovered scale {scale:e}, true {:e}, relative error {rel:+.2e}",
        1.0 / UA_PER_DSF
    );
    assert!(rel.abs() < 0.01, "relative error {rel}");

    // Recomputed independently: the true DSF integrates to RHO with these weights.
    let dirs: Vec<_> = p.set.samples.iter().map(|s| s.outgoing).collect();
    let w = solid_angle_weights(&dirs).unwrap();
    let truth: f64 = dirs.iter().zip(&w).map(|(d, w)| RHO / PI * d.z() * w).sum();
    assert!((truth / RHO - 1.0).abs() < 0.01, "{truth}");
    // And the values are the Lambertian BSDF, RHO/pi, on average over the hemisphere.
    let mean: f64 = p
        .set
        .samples
        .iter()
        .zip(&w)
        .map(|(s, w)| s.value * s.outgoing.z() * w)
        .sum::<f64>()
        / PI;
    assert!((mean * PI / RHO - 1.0).abs() < 0.01, "{mean}");

    // The weights matter: equal weights (the dense specular patch counted like everything else)
    // would miss by more than the tolerance.
    let naive_integral: f64 = p
        .set
        .samples
        .iter()
        .map(|s| s.value / scale * s.outgoing.z() * 2.0 * PI / dirs.len() as f64)
        .sum();
    let naive_scale = RHO / naive_integral;
    let naive_rel = naive_scale * UA_PER_DSF - 1.0;
    println!("equal weights would give relative error {naive_rel:+.2e}");
    assert!(naive_rel.abs() > 0.01);
}

#[test]
fn lambertian_raw_export_with_explicit_scale() {
    let mut rng = Rng(7);
    let angles = pgii_angles(&mut rng);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("white_30.txt");
    write_export(&path, &angles, &mut rng);
    let text = std::fs::read(&path).unwrap();
    // Without a choice: an error that lists the choices.
    let e = read(&text[..], "white_30.txt", &ReadOptions::default()).unwrap_err();
    assert!(e.to_string().contains("--scale S"), "{e}");
    let mut p = read(
        &text[..],
        "white_30.txt",
        &ReadOptions {
            flip: false,
            raw: RawHandling::Uncalibrated,
        },
    )
    .unwrap();
    let c = Calibration::scale_by(1.0 / UA_PER_DSF).unwrap();
    let r = calibrate(
        &mut p,
        "white_30.txt",
        Some(&c),
        &InputPolicy {
            allow_truncated: true,
        },
    )
    .unwrap();
    assert_eq!(r.applied, c);
    // Well inside the hemisphere the noise is small (1% at the normal, 2% at z = 0.5):
    // every value is RHO/pi within 4 sigma, and their mean within 0.2%.
    let inner: Vec<f64> = p
        .set
        .samples
        .iter()
        .filter(|s| s.outgoing.z() > 0.5)
        .map(|s| s.value * PI / RHO)
        .collect();
    for v in &inner {
        assert!((v - 1.0).abs() < 0.08, "{v}");
    }
    let mean = inner.iter().sum::<f64>() / inner.len() as f64;
    assert!((mean - 1.0).abs() < 0.002, "{mean}");
}
