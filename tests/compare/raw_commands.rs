//! Raw Mountain exports through every command that fits or compares, with each calibration
//! option, run as a user runs them (the built `goniod` binary): `fit walter`, `fit ward`,
//! `compare` and `stability`, each with `--beam-signal/--aperture-sr`, `--reference/
//! --reference-reflectance`, `--scale` and `--relative`. The exports are small synthetic
//! files of a known glossy paper measured with a known beam signal and aperture; the outputs
//! must carry the calibrated values (the true ones for the absolute routes, the true ones
//! times beam x aperture for `--relative`) and say "relative units" where they are relative.

use crate::raw_support;

use goniod::bsdf::{Angles, Bsdf};
use goniod::formats::pabopto::calibration::RELATIVE_UNITS;
use raw_support::*;
use serde_json::Value;
use std::path::{Path, PathBuf};

/// The detector signal per unit DSF of every synthetic export.
const K: f64 = BEAM_UA * APERTURE_SR;

struct Data {
    _dir: tempfile::TempDir,
    root: PathBuf,
    files: Vec<String>,
    reference: String,
}

/// Two incidences of the Walter paper and a Lambertian R = 0.99 standard at the first one.
fn data() -> Data {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().to_path_buf();
    // Small files, with a floor that gives negative values near the horizon.
    let s = Sampling {
        max_theta: 89.5,
        floor_ua: 1e-3,
        ..Sampling::coarse()
    };
    let files = [(20.0, 31), (45.0, 32)]
        .iter()
        .map(|&(t, seed)| {
            let w = write_raw(
                &root,
                &format!("p{t}.txt"),
                &walter_paper(),
                t,
                &s,
                seed,
                None,
            );
            assert!(w.negative > 0, "the noise floor gives negative values");
            w.path.display().to_string()
        })
        .collect();
    let r = write_raw(&root, "white.txt", &lambertian(0.99), 20.0, &s, 33, None);
    Data {
        _dir: dir,
        root,
        files,
        reference: r.path.display().to_string(),
    }
}

/// (name, options, factor of the stored values over the true DSF).
fn routes(d: &Data) -> Vec<(&'static str, Vec<String>, f64)> {
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    vec![
        (
            "beam",
            s(&[
                "--beam-signal",
                &BEAM_UA.to_string(),
                "--aperture-sr",
                &APERTURE_SR.to_string(),
            ]),
            1.0,
        ),
        (
            "reference",
            s(&[
                "--reference",
                &d.reference,
                "--reference-reflectance",
                "0.99",
            ]),
            1.0,
        ),
        ("scale", s(&["--scale", &(1.0 / K).to_string()]), 1.0),
        ("relative", s(&["--relative"]), K),
    ]
}

fn args<'a>(head: &[&'a str], files: &'a [String], tail: &'a [String]) -> Vec<&'a str> {
    let mut v: Vec<&str> = head.to_vec();
    v.extend(files.iter().map(String::as_str));
    v.extend(tail.iter().map(String::as_str));
    v
}

fn json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

fn close(got: f64, want: f64, tol: f64, what: &str) {
    assert!(
        (got / want - 1.0).abs() < tol,
        "{what}: {got} vs {want} (tolerance {tol})"
    );
}

#[test]
fn fit_walter_with_each_calibration() {
    let d = data();
    let truth = walter_paper().front.unwrap();
    for (name, opts, factor) in routes(&d) {
        let out = d.root.join(format!("walter-{name}.json"));
        let tt = d.root.join(format!("walter-{name}.xml"));
        let mut tail = opts.clone();
        tail.extend(
            [
                "--out",
                out.to_str().unwrap(),
                "--ttree",
                tt.to_str().unwrap(),
                "--ttree-res",
                "4",
                "--restarts",
                "2",
            ]
            .map(String::from),
        );
        let said = ok(&args(&["fit", "walter"], &d.files, &tail));
        let p = json(&out);
        let f = &p["front"];
        println!(
            "{name}: kd {} ksr {} alpha_r {} f0r {}",
            f["kd"], f["ksr"], f["alpha_r"], f["f0r"]
        );
        // The linear weights carry the calibration; the shape does not.
        close(f["kd"].as_f64().unwrap(), truth.kd * factor, 0.03, name);
        close(f["ksr"].as_f64().unwrap(), truth.ksr * factor, 0.05, name);
        close(f["alpha_r"].as_f64().unwrap(), truth.alpha_r, 0.05, name);
        let xml = std::fs::read_to_string(&tt).unwrap();
        if name == "relative" {
            assert_eq!(p["units"], RELATIVE_UNITS, "{p}");
            assert!(said.contains(RELATIVE_UNITS), "{said}");
            assert!(xml.contains(RELATIVE_UNITS), "the tree says so too");
        } else {
            assert!(p.get("units").is_none(), "{p}");
            assert!(!xml.contains(RELATIVE_UNITS));
        }
    }
}

#[test]
fn fit_ward_with_each_calibration() {
    let d = data();
    let truth = walter_paper();
    // Off-peak directions of the first incidence, where the tree is smooth.
    let i = radiance_dir(Angles::new(20.0, 0.0));
    let probes: Vec<_> = [(40.0, 90.0), (30.0, 270.0), (55.0, 0.0), (10.0, 60.0)]
        .iter()
        .map(|&(t, p)| radiance_dir(Angles::new(t, p)))
        .collect();
    let mut seen: Vec<(String, Vec<f64>)> = Vec::new();
    for (name, opts, factor) in routes(&d) {
        let out = d.root.join(format!("ward-{name}.xml"));
        let summary = d.root.join(format!("ward-{name}.json"));
        let mut tail = opts.clone();
        tail.extend(
            [
                "--out",
                out.to_str().unwrap(),
                "--resolution",
                "4",
                "--summary",
                summary.to_str().unwrap(),
            ]
            .map(String::from),
        );
        let said = ok(&args(&["fit", "ward"], &d.files, &tail));
        let text = std::fs::read_to_string(&out).unwrap();
        let model = goniod::formats::xml::read(&text, out.to_str().unwrap()).unwrap();
        let v: Vec<f64> = probes.iter().map(|&o| model.eval(i, o)).collect();
        for (&o, &got) in probes.iter().zip(&v) {
            close(
                got,
                truth.eval(i, o) * factor,
                0.25,
                &format!("{name} at {o:?}"),
            );
        }
        let s = json(&summary);
        if name == "relative" {
            assert_eq!(s["units"], RELATIVE_UNITS);
            assert!(text.contains(RELATIVE_UNITS), "the XML says so");
            assert!(said.contains(RELATIVE_UNITS), "{said}");
        } else {
            assert_eq!(s["units"], "1/sr");
            assert!(!text.contains(RELATIVE_UNITS));
        }
        seen.push((name.to_string(), v.iter().map(|x| x / factor).collect()));
    }
    // Every calibration gives the same tree up to its scale.
    let (_, first) = &seen[0];
    for (name, v) in &seen[1..] {
        for (a, b) in first.iter().zip(v) {
            close(*b, *a, 0.02, &format!("{name} against beam"));
        }
    }
}

#[test]
fn compare_with_each_calibration() {
    let d = data();
    let truth = walter_paper().front.unwrap();
    for (name, opts, factor) in routes(&d) {
        let out = d.root.join(format!("cmp-{name}"));
        let mut tail = opts.clone();
        tail.extend(
            [
                "--quick",
                "--candidates",
                "walter-params,ward-tt3-g4",
                "--out",
                out.to_str().unwrap(),
            ]
            .map(String::from),
        );
        ok(&args(&["compare"], &d.files, &tail));
        let c = json(&out.join("candidates.json"));
        let p = json(&out.join("models/walter-params.json"));
        close(
            p["front"]["kd"].as_f64().unwrap(),
            truth.kd * factor,
            0.03,
            name,
        );
        let md = std::fs::read_to_string(out.join("candidates.md")).unwrap();
        let tree = std::fs::read_to_string(out.join("models/ward-tt3-g4.xml")).unwrap();
        assert_eq!(c["candidates"].as_array().unwrap().len(), 2, "{c}");
        if name == "relative" {
            assert_eq!(c["units"], RELATIVE_UNITS);
            assert!(md.contains(RELATIVE_UNITS), "{md}");
            assert!(tree.contains(RELATIVE_UNITS));
            assert_eq!(p["units"], RELATIVE_UNITS);
        } else {
            assert_eq!(c["units"], "1/sr");
            assert!(!md.contains(RELATIVE_UNITS), "{md}");
            assert!(!tree.contains(RELATIVE_UNITS));
        }
    }
}

#[test]
fn stability_with_each_calibration() {
    let d = data();
    let truth = walter_paper().front.unwrap();
    let kd_at = goniod::fit::stability::quantities(goniod::fit::stability::Method::Walter)
        .iter()
        .position(|q| q.0 == "kd")
        .unwrap();
    for (name, opts, factor) in routes(&d) {
        let out = d.root.join(format!("stab-{name}"));
        let mut tail = opts.clone();
        tail.extend(
            [
                "--quick",
                "--seeds",
                "1",
                "--methods",
                "walter",
                "--out",
                out.to_str().unwrap(),
            ]
            .map(String::from),
        );
        ok(&args(&["stability"], &d.files, &tail));
        let s = json(&out.join("stability.json"));
        // The unperturbed trial (noise level 0) is the fit of the calibrated files.
        let base = s["trials"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["kind"] == "noise" && t["level"] == 0.0)
            .unwrap_or_else(|| panic!("no unperturbed trial: {s}"));
        let kd = base["values"][kd_at].as_f64().unwrap();
        close(kd, truth.kd * factor, 0.03, name);
        let md = std::fs::read_to_string(out.join("stability.md")).unwrap();
        assert_eq!(md.contains(RELATIVE_UNITS), name == "relative", "{md}");
    }
}
