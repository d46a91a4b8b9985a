//! pab-opto files goniod writes, fed to RADIANCE's `pabopto2bsdf` (REFERENCE §3, §8).
//!
//! * goniod writes three files (a Walter reflection lobe over a diffuse floor, sampled on
//!   pgII-like rings, front reflection at incident theta 0, 30 and 60); `pabopto2bsdf` accepts
//!   them (exit 0, a non-empty SIR file) and `bsdf2ttree -g 4` turns the result into a tensor
//!   tree. The same sets written as DSF give the same tree values. In RADIANCE's own library the
//!   tree peaks at the mirror direction and, away from the peak (which RADIANCE's lobes
//!   flatten), is within 25% of the sampled model: the writer's coordinates hold end to end.
//! * `pabopto2bsdf` refuses a single file: asserted, so the multi-file requirement is on record.
//! * The same measurements in instrument coordinates (`#upphi 30`, flipped to the back side)
//!   given to `pabopto2bsdf -t` produce the same BSDF as goniod's reading of them (flip +
//!   upphi), written back in plain coordinates: goniod's transform is RADIANCE's. Two negative
//!   controls (phi not mirrored, upphi with the wrong sign) show the comparison can fail.

use crate::common;

use goniod::bsdf::geom::{Angles, Component, Dir, Hemisphere, Side};
use goniod::bsdf::measured::{IncidentSet, Sample};
use goniod::bsdf::walter::WalterParams;
use goniod::formats::pabopto::{
    read_str, write, RawHandling, ReadOptions, WriteFormat, WriteHeader,
};
use std::path::{Path, PathBuf};

fn model() -> WalterParams {
    WalterParams {
        kd: 0.3,
        ksr: 1.0,
        f0r: 0.3,
        alpha_r: 0.2,
        kst: 0.0,
        eta_i: 1.0,
        eta_o: 1.5,
        f0t: 0.04,
        alpha_t: 0.2,
    }
}

/// Rings of constant theta 3 degrees apart, a sample about every degree of arc (coarser than a
/// pgII so the test stays quick), front hemisphere only.
fn ring_dirs() -> Vec<Dir> {
    let mut v = Vec::new();
    let mut t: f64 = 1.5;
    while t < 89.0 {
        let n = (360.0 * t.to_radians().sin()).round().max(8.0) as usize;
        for k in 0..n {
            v.push(Angles::new(t, (360.0 * k as f64 / n as f64 + 7.0 * t) % 360.0).dir());
        }
        t += 3.0;
    }
    v
}

fn measured(theta_in: f64) -> IncidentSet {
    measured_with(theta_in, |_| 1.0)
}

/// An anisotropic variant: the lobe times 1 + 0.5 sin(phi_out), which is neither symmetric about
/// the plane of incidence nor invariant under rotation, so a wrong flip or upphi shows.
fn skewed(theta_in: f64) -> IncidentSet {
    measured_with(theta_in, |o| 1.0 + 0.5 * o.angles().phi.to_radians().sin())
}

fn measured_with(theta_in: f64, gain: impl Fn(Dir) -> f64) -> IncidentSet {
    let p = model();
    let incident = Angles::new(theta_in, 0.0).dir();
    IncidentSet {
        incident,
        component: Component::new(Side::Front, Hemisphere::Reflection),
        samples: ring_dirs()
            .into_iter()
            .map(|o| Sample {
                outgoing: o,
                value: p.eval_vec(incident.vec(), o.vec()) * gain(o),
            })
            .collect(),
        label: Some("walter lobe".into()),
    }
}

const THETAS: [f64; 3] = [0.0, 30.0, 60.0];

fn write_plain(dir: &Path, tag: &str, sets: &[IncidentSet]) -> Vec<PathBuf> {
    sets.iter()
        .enumerate()
        .map(|(k, s)| {
            let path = dir.join(format!("{tag}_{k}.txt"));
            let mut buf = Vec::new();
            let r = write(s, &WriteHeader::default(), &mut buf).unwrap();
            assert_eq!(r.written, s.len());
            std::fs::write(&path, buf).unwrap();
            path
        })
        .collect()
}

fn pabopto2bsdf(
    rad: &common::Radiance,
    args: &[&str],
    files: &[PathBuf],
) -> (bool, Vec<u8>, String) {
    let out = rad
        .cmd("pabopto2bsdf")
        .args(args)
        .args(files)
        .output()
        .expect("run pabopto2bsdf");
    (
        out.status.success(),
        out.stdout,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// SIR → tensor tree XML with `bsdf2ttree -g 4`.
fn ttree(rad: &common::Radiance, dir: &Path, sir: &[u8], tag: &str) -> PathBuf {
    let sir_path = dir.join(format!("{tag}.sir"));
    std::fs::write(&sir_path, sir).unwrap();
    let out = rad
        .cmd("bsdf2ttree")
        .current_dir(dir)
        .arg("-g")
        .arg("4")
        .arg(&sir_path)
        .output()
        .expect("run bsdf2ttree");
    assert!(
        out.status.success(),
        "bsdf2ttree failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!out.stdout.is_empty());
    let xml = dir.join(format!("{tag}.xml"));
    std::fs::write(&xml, out.stdout).unwrap();
    xml
}

/// Y values from `pyradiance.bsdf.query` for (theta_in, phi_in, theta_out, phi_out) rows.
fn query(rad: &common::Radiance, xml: &Path, rows: &[[f64; 4]]) -> Vec<f64> {
    let script = "import sys, pyradiance.bsdf as b\n\
                  sd = b.load_file(sys.argv[1])\n\
                  for line in sys.stdin:\n\
                  \x20   a = [float(x) for x in line.split()]\n\
                  \x20   print(repr(float(b.query(sd, a[0], a[1], a[2], a[3])[1])))\n";
    let mut child = rad
        .python()
        .arg("-c")
        .arg(script)
        .arg(xml)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run python");
    let text: String = rows
        .iter()
        .map(|r| format!("{} {} {} {}\n", r[0], r[1], r[2], r[3]))
        .collect();
    use std::io::Write as _;
    child
        .stdin
        .take()
        .unwrap()
        .write_all(text.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "pyradiance query failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| l.trim().parse::<f64>().unwrap())
        .collect()
}

#[test]
fn pabopto2bsdf_accepts_goniod_files() {
    let Some(rad) = common::radiance("pabopto2bsdf_accepts_goniod_files") else {
        return;
    };
    let dir = common::tempdir();
    let sets: Vec<IncidentSet> = THETAS.iter().map(|&t| measured(t)).collect();
    let files = write_plain(dir.path(), "plain", &sets);

    // goniod reads its own files back to the same numbers.
    for (f, s) in files.iter().zip(&sets) {
        let text = std::fs::read_to_string(f).unwrap();
        let back = read_str(&text, &f.display().to_string(), &ReadOptions::default()).unwrap();
        assert_eq!(back.set.len(), s.len());
        for (a, b) in back.set.samples.iter().zip(&s.samples) {
            assert_eq!(a.value, b.value);
        }
    }

    // One file is refused.
    let (ok, _, err) = pabopto2bsdf(&rad, &[], &files[..1]);
    assert!(!ok, "pabopto2bsdf accepted a single file; stderr: {err}");

    // Three are accepted.
    let (ok, sir, err) = pabopto2bsdf(&rad, &[], &files);
    assert!(ok, "pabopto2bsdf failed: {err}");
    assert!(sir.len() > 100, "SIR output is {} bytes", sir.len());
    let xml = ttree(&rad, dir.path(), &sir, "plain");

    // In RADIANCE's library: the peak at the mirror direction, the model's values.
    let p = model();
    let mut rows = Vec::new();
    for &ti in &THETAS[1..] {
        rows.push([ti, 0.0, ti, 180.0]); // mirror
        rows.push([ti, 0.0, ti, 0.0]); // back toward the source
        rows.push([ti, 0.0, 50.0, 90.0]); // off to the side
    }
    let got = query(&rad, &xml, &rows);
    for (k, r) in rows.iter().enumerate() {
        let i = Angles::new(r[0], r[1]).dir();
        let o = Angles::new(r[2], r[3]).dir();
        let want = p.eval_vec(i.vec(), o.vec());
        println!("{r:?}: RADIANCE {:.4} model {want:.4}", got[k]);
    }
    // The same sets written as DSF (BSDF x |cos theta_out|) give RADIANCE the same BSDF: the
    // writer's DSF and RADIANCE's reading of it agree.
    let dsf_files: Vec<PathBuf> = sets
        .iter()
        .enumerate()
        .map(|(k, s)| {
            let path = dir.path().join(format!("dsf_{k}.txt"));
            let mut buf = Vec::new();
            let h = WriteHeader {
                sample_name: None,
                format: WriteFormat::Dsf,
            };
            write(s, &h, &mut buf).unwrap();
            std::fs::write(&path, buf).unwrap();
            path
        })
        .collect();
    let (ok, sir_dsf, err) = pabopto2bsdf(&rad, &[], &dsf_files);
    assert!(ok, "pabopto2bsdf failed on DSF files: {err}");
    let got_dsf = query(&rad, &ttree(&rad, dir.path(), &sir_dsf, "dsf"), &rows);
    for (a, b) in got.iter().zip(&got_dsf) {
        assert!(
            (a - b).abs() <= 1e-3 * a.abs().max(b.abs()),
            "BSDF file {a}, DSF file {b}"
        );
    }

    for ti in 0..2 {
        let (mirror, retro, side) = (got[3 * ti], got[3 * ti + 1], got[3 * ti + 2]);
        assert!(
            mirror > 2.0 * retro && mirror > 2.0 * side,
            "theta_in {}: mirror {mirror}, retro {retro}, side {side}",
            THETAS[ti + 1]
        );
        // Away from the peak the lobe model is close to the data (RADIANCE's lobes smooth it).
        let i = Angles::new(THETAS[ti + 1], 0.0).dir();
        let want = p.eval_vec(i.vec(), Angles::new(50.0, 90.0).dir().vec());
        assert!(
            (side / want - 1.0).abs() < 0.25,
            "side {side} vs model {want}"
        );
    }
}

/// The measurements as an instrument would write them on the back side in its own frame:
/// RADIANCE (θ, φ) = flip then rotate of the file's (θf, φf), so θf = 180 − θ and
/// φf = 360 − (φ − 90 + upphi).
fn instrument_text(set: &IncidentSet, upphi: f64) -> String {
    let to_file = |a: Angles| {
        let phi = (360.0 - (a.phi - 90.0 + upphi)).rem_euclid(360.0);
        (180.0 - a.theta, phi)
    };
    let (ti, pi) = to_file(set.incident.angles());
    let mut t = format!(
        "#sample_name \"instrument frame\"\n#format: theta phi BSDF\n#upphi {upphi}\n\
         #intheta {ti}\n#inphi {pi}\n"
    );
    for s in &set.samples {
        let (th, ph) = to_file(s.outgoing.angles());
        t.push_str(&format!("{th} {ph} {}\n", s.value));
    }
    t
}

#[test]
fn flip_and_upphi_agree_with_pabopto2bsdf() {
    let Some(rad) = common::radiance("flip_and_upphi_agree_with_pabopto2bsdf") else {
        return;
    };
    let dir = common::tempdir();
    let upphi = 30.0;
    let sets: Vec<IncidentSet> = THETAS.iter().map(|&t| skewed(t)).collect();

    // Instrument-frame files, for RADIANCE with -t.
    let inst: Vec<PathBuf> = sets
        .iter()
        .enumerate()
        .map(|(k, s)| {
            let path = dir.path().join(format!("inst_{k}.txt"));
            std::fs::write(&path, instrument_text(s, upphi)).unwrap();
            path
        })
        .collect();
    let (ok, sir_t, err) = pabopto2bsdf(&rad, &["-t"], &inst);
    assert!(ok, "pabopto2bsdf -t failed: {err}");

    // goniod reads them with flip, then writes plain files.
    let opts = ReadOptions {
        flip: true,
        raw: RawHandling::Reject,
    };
    let reread: Vec<IncidentSet> = inst
        .iter()
        .map(|f| {
            let text = std::fs::read_to_string(f).unwrap();
            let p = read_str(&text, &f.display().to_string(), &opts).unwrap();
            assert_eq!(p.header.upphi, upphi);
            p.set
        })
        .collect();
    for (a, b) in reread.iter().zip(&sets) {
        assert_eq!(a.component, b.component);
        assert!(a.incident.angle_to(b.incident) < 1e-9);
        for (x, y) in a.samples.iter().zip(&b.samples) {
            assert!(x.outgoing.angle_to(y.outgoing) < 1e-9);
        }
    }
    let plain = write_plain(dir.path(), "reread", &reread);
    let (ok, sir_g, err) = pabopto2bsdf(&rad, &[], &plain);
    assert!(ok, "pabopto2bsdf failed: {err}");

    let xml_t = ttree(&rad, dir.path(), &sir_t, "radiance_flip");
    let xml_g = ttree(&rad, dir.path(), &sir_g, "goniod_flip");
    let mut rows = Vec::new();
    for &ti in &[0.0, 20.0, 45.0] {
        for &pi in &[0.0, 90.0] {
            for k in 0..12 {
                rows.push([ti, pi, 5.0 + 7.0 * k as f64, 30.0 * k as f64]);
            }
        }
    }
    let a = query(&rad, &xml_t, &rows);
    let b = query(&rad, &xml_g, &rows);
    let mut worst: f64 = 0.0;
    for (x, y) in a.iter().zip(&b) {
        worst = worst.max((x - y).abs() / x.abs().max(y.abs()).max(1e-9));
    }
    println!("pabopto2bsdf -t on instrument files vs goniod flip+upphi: max rel diff {worst:.2e}");
    assert!(worst < 1e-3, "max relative difference {worst}");

    // Negative control: the comparison sees a transform that is off. Mirroring phi (a flip
    // without its 360 - phi) or turning by 180 - 2 upphi (upphi with the wrong sign) changes
    // RADIANCE's answer far beyond the tolerance.
    let mirror = |d: Dir| Dir::from_xyz(d.x(), -d.y(), d.z()).unwrap();
    let turn = |d: Dir| d.rotated_z((180.0 - 2.0 * upphi).to_radians());
    for (name, wrong) in [
        ("phi not mirrored", &mirror as &dyn Fn(Dir) -> Dir),
        ("upphi sign", &turn),
    ] {
        let bad: Vec<IncidentSet> = reread
            .iter()
            .map(|s| IncidentSet {
                incident: wrong(s.incident),
                samples: s
                    .samples
                    .iter()
                    .map(|x| Sample {
                        outgoing: wrong(x.outgoing),
                        value: x.value,
                    })
                    .collect(),
                ..s.clone()
            })
            .collect();
        let files = write_plain(dir.path(), "bad", &bad);
        let (ok, sir, err) = pabopto2bsdf(&rad, &[], &files);
        assert!(ok, "{err}");
        let xml = ttree(&rad, dir.path(), &sir, "bad");
        let c = query(&rad, &xml, &rows);
        let off = a
            .iter()
            .zip(&c)
            .map(|(x, y)| (x - y).abs() / x.abs().max(y.abs()).max(1e-9))
            .fold(0.0f64, f64::max);
        println!("control '{name}': max rel diff {off:.2e}");
        assert!(off > 0.05, "control '{name}' went unnoticed ({off})");
    }
}
