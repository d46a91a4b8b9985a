//! `goniod fit walter` end to end: pab-opto files in, PARAMS.json / .cal / TensorTree3 XML out,
//! `goniod query` on the result, and the .cal file evaluated by RADIANCE's own `rcalc`.

use crate::common;
use crate::fit_walter_support;

use fit_walter_support::*;
use goniod::bsdf::walter::WalterModel;
use goniod::bsdf::{Angles, Bsdf};
use goniod::formats::pabopto::{write, WriteFormat, WriteHeader};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn write_files(dir: &Path, truth: &goniod::bsdf::walter::WalterParams) -> Vec<PathBuf> {
    let mut pl = plan(front(&[0.0, 20.0, 40.0, 60.0]), truth.eta_o, 0.0, 31);
    pl.along_deg = 1.0;
    let s = synth(truth, &pl);
    let mut files = Vec::new();
    for (k, set) in s.sets.iter().enumerate() {
        let p = dir.join(format!("m{k}.txt"));
        let mut f = std::fs::File::create(&p).unwrap();
        let h = WriteHeader {
            sample_name: Some("synthetic".into()),
            format: WriteFormat::Bsdf,
        };
        write(set, &h, &mut f).unwrap();
        files.push(p);
    }
    files
}

fn truth() -> goniod::bsdf::walter::WalterParams {
    params(0.05, 0.8, 0.05, 0.2, 0.6, 1.5, 0.25)
}

#[test]
fn fit_walter_writes_params_cal_and_tree() {
    let dir = common::tempdir();
    let files = write_files(dir.path(), &truth());
    let out = dir.path().join("PARAMS.json");
    let cal = dir.path().join("m.cal");
    let xml = dir.path().join("m.xml");
    let r = Command::new(common::goniod_bin())
        .args(["fit", "walter"])
        .args(&files)
        .arg("--out")
        .arg(&out)
        .arg("--cal")
        .arg(&cal)
        .arg("--ttree")
        .arg(&xml)
        .args(["--ttree-res", "5", "--seed", "3", "--restarts", "3"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(
        r.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&r.stderr)
    );
    assert!(
        stdout.contains(&format!("bsdf2ttree -t3 -f {} walter", cal.display())),
        "{stdout}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(v["model"], "walter");
    assert!(v["back"].is_null());
    let mut keys: Vec<&str> = v["front"]
        .as_object()
        .unwrap()
        .keys()
        .map(|k| k.as_str())
        .collect();
    keys.sort();
    assert_eq!(
        keys,
        ["alpha_r", "alpha_t", "eta_i", "eta_o", "f0r", "f0t", "kd", "ksr", "kst"]
    );
    let fit = v["fit"].as_object().unwrap();
    for k in [
        "samples",
        "restarts",
        "seconds",
        "objective",
        "metric",
        "converged",
        "warnings",
        "per_incident",
    ] {
        assert!(fit.contains_key(k), "missing fit.{k}");
    }
    assert_eq!(fit["restarts"], 3);
    assert_eq!(fit["metric"], "ngan_l2");
    assert_eq!(fit["converged"], true);
    assert_eq!(fit["per_incident"].as_array().unwrap().len(), 4);
    for p in fit["per_incident"].as_array().unwrap() {
        assert!(p["theta"].is_number() && p["phi"].is_number() && p["rel_rms"].is_number());
    }
    // Noise-free files: the solid-angle weights come from the Voronoi cells of the samples
    // (not the generator), which must not matter for exact data.
    let p: goniod::bsdf::walter::WalterParams = serde_json::from_value(v["front"].clone()).unwrap();
    let (which, err) = worst_relative(&truth(), &p);
    assert!(err < 0.01, "{which} off by {err}: {p:?}");
    assert!(std::fs::read_to_string(&xml)
        .unwrap()
        .contains("TensorTree3"));
    assert!(std::fs::read_to_string(&cal)
        .unwrap()
        .contains("walter(ix,iy,iz,ox,oy,oz)"));

    // `goniod query PARAMS.json` evaluates the fitted model.
    let mut q = Command::new(common::goniod_bin())
        .arg("query")
        .arg(&out)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let pairs = [
        (20.0, 0.0, 20.0, 180.0),
        (40.0, 0.0, 160.0, 180.0),
        (0.0, 0.0, 50.0, 90.0),
    ];
    let input: String = pairs
        .iter()
        .map(|(a, b, c, d)| format!("{a} {b} {c} {d}\n"))
        .collect();
    q.stdin.take().unwrap().write_all(input.as_bytes()).unwrap();
    let o = q.wait_with_output().unwrap();
    assert!(o.status.success());
    let model = WalterModel {
        front: Some(p),
        back: None,
    };
    for (line, (a, b, c, d)) in String::from_utf8_lossy(&o.stdout).lines().zip(pairs) {
        let got: f64 = line.trim().parse().unwrap();
        let want = model.eval(Angles::new(a, b).dir(), Angles::new(c, d).dir());
        assert!(
            (got - want).abs() <= 1e-9 * want.abs().max(1e-12),
            "{got} vs {want}"
        );
    }
}

#[test]
fn fit_walter_names_bad_input() {
    let dir = common::tempdir();
    let bad = dir.path().join("bad.txt");
    std::fs::write(
        &bad,
        "#format: theta phi BSDF\n#intheta 10\n#inphi 0\n20 0 x\n",
    )
    .unwrap();
    let r = Command::new(common::goniod_bin())
        .args(["fit", "walter"])
        .arg(&bad)
        .arg("--out")
        .arg(dir.path().join("P.json"))
        .output()
        .unwrap();
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("bad.txt"), "{err}");
    let r = Command::new(common::goniod_bin())
        .args(["fit", "walter", "--objective", "l3"])
        .arg(&bad)
        .arg("--out")
        .arg(dir.path().join("P.json"))
        .output()
        .unwrap();
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("unknown objective"));
}

#[test]
fn cal_file_matches_radiance_rcalc() {
    let Some(rad) = common::radiance("cal_file_matches_radiance_rcalc") else {
        return;
    };
    let dir = common::tempdir();
    let mut back = truth();
    back.kd = 0.2;
    back.alpha_r = 0.1;
    let model = WalterModel {
        front: Some(truth()),
        back: Some(back),
    };
    let cal = dir.path().join("w.cal");
    std::fs::write(&cal, model.to_cal()).unwrap();
    let dirs = [
        ((20.0, 0.0), (30.0, 170.0)),
        ((20.0, 0.0), (150.0, 185.0)),
        ((60.0, 40.0), (60.0, 220.0)),
        ((150.0, 10.0), (120.0, 200.0)),
        ((150.0, 10.0), (40.0, 200.0)),
        ((0.0, 0.0), (179.0, 0.0)),
    ];
    let mut input = String::new();
    for (i, o) in dirs {
        let a = Angles::new(i.0, i.1).dir();
        let b = Angles::new(o.0, o.1).dir();
        input.push_str(&format!(
            "{:.17e} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e}\n",
            a.x(),
            a.y(),
            a.z(),
            b.x(),
            b.y(),
            b.z()
        ));
    }
    let mut c = rad.cmd("rcalc");
    c.arg("-f")
        .arg(&cal)
        .arg("-e")
        .arg("$1=walter($1,$2,$3,$4,$5,$6)")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut ch = c.spawn().unwrap();
    ch.stdin
        .take()
        .unwrap()
        .write_all(input.as_bytes())
        .unwrap();
    let o = ch.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), dirs.len(), "{text}");
    for (line, (i, o)) in lines.iter().zip(dirs) {
        let got: f64 = line.trim().parse().unwrap();
        let want = model.eval(Angles::new(i.0, i.1).dir(), Angles::new(o.0, o.1).dir());
        assert!(
            (got - want).abs() <= 1e-5 * want.abs() + 1e-12,
            "{i:?} -> {o:?}: rcalc {got}, goniod {want}"
        );
    }
}
