//! `goniod query` and `goniod info` as a user runs them: a model file, lines on stdin.

use crate::common;

use std::io::Write;
use std::process::{Command, Stdio};

const GLASS: &str = r#"{"kd":0.05,"ksr":1.0,"f0r":0.04,"alpha_r":0.08,"kst":0.9,"eta_i":1.0,"eta_o":1.5,"f0t":0.04,"alpha_t":0.15}"#;

fn run_query(model: &std::path::Path, input: &str) -> std::process::Output {
    let mut child = Command::new(common::goniod_bin())
        .arg("query")
        .arg(model)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn goniod");
    // A process refusing its model exits without reading its input; how much of the input
    // it took first depends on timing, so a broken pipe here is that refusal, and the exit
    // status and stderr below are what the tests judge.
    let written = child
        .stdin
        .take()
        .expect("stdin")
        .write_all(input.as_bytes());
    if let Err(e) = written {
        assert_eq!(e.kind(), std::io::ErrorKind::BrokenPipe, "write stdin: {e}");
    }
    child.wait_with_output().expect("wait")
}

#[test]
fn query_prints_one_value_per_line_in_order() {
    let dir = common::tempdir();
    let path = dir.path().join("glass.json");
    std::fs::write(&path, GLASS).unwrap();
    let params: goniod::bsdf::walter::WalterParams = serde_json::from_str(GLASS).unwrap();
    let pairs = [
        (0.0, 0.0, 0.0, 0.0),
        (30.0, 0.0, 30.0, 180.0),
        (30.0, 0.0, 150.0, 180.0),
        (150.0, 90.0, 20.0, 270.0),
        (60.0, 10.0, 45.0, 100.0),
    ];
    let input: String = pairs
        .iter()
        .map(|p| format!("{} {} {} {}\n", p.0, p.1, p.2, p.3))
        .collect::<String>()
        + "\n# a comment\n";
    let out = run_query(&path, &input);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let values: Vec<f64> = text.lines().map(|l| l.parse().unwrap()).collect();
    assert_eq!(values.len(), pairs.len());
    for (p, v) in pairs.iter().zip(&values) {
        let i = goniod::bsdf::Angles::new(p.0, p.1).dir().vec();
        let o = goniod::bsdf::Angles::new(p.2, p.3).dir().vec();
        let want = params.eval_vec(i, o);
        assert!(
            (v - want).abs() <= 1e-9 * want.abs().max(1e-300),
            "{p:?}: {v} vs {want}"
        );
    }
    // At least 9 significant digits are printed.
    let first = text.lines().next().unwrap();
    let mantissa = first.split('e').next().unwrap().replace(['.', '-'], "");
    assert!(mantissa.len() >= 9, "{first}");
}

#[test]
fn query_names_the_bad_line() {
    let dir = common::tempdir();
    let path = dir.path().join("glass.json");
    std::fs::write(&path, GLASS).unwrap();
    let out = run_query(&path, "10 0 10 180\n10 0 abc 180\n");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 2") && err.contains("theta_out"), "{err}");
    // The good line before it was answered.
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 1);
}

#[test]
fn bad_model_file_is_a_clear_error() {
    let dir = common::tempdir();
    let path = dir.path().join("broken.json");
    std::fs::write(&path, "{\"kd\": 0.1, ").unwrap();
    let out = run_query(&path, "0 0 0 0\n");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("broken.json"), "{err}");
    let out = run_query(&dir.path().join("missing.xml"), "");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.xml"));
}

#[test]
fn info_reports_normal_incidence_json() {
    let dir = common::tempdir();
    let path = dir.path().join("glass.json");
    std::fs::write(&path, GLASS).unwrap();
    let out = Command::new(common::goniod_bin())
        .args(["info", "--json"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    common::assert_numbers_for_people(&String::from_utf8_lossy(&out.stdout));
    let ni = v["normal_incidence"].as_array().unwrap();
    assert_eq!(ni.len(), 2);
    let r = ni[0]["reflectance"].as_f64().unwrap();
    let t = ni[0]["transmittance"].as_f64().unwrap();
    // kd 0.05 alone gives R 0.05; Fresnel adds ~0.04; transmission is most of the rest.
    assert!(r > 0.05 && r < 0.2, "R {r}");
    assert!(t > 0.6 && t < 1.0, "T {t}");
}

/// `goniod query` on every shared XML file against RADIANCE's own library (`pyradiance`).
#[test]
fn query_xml_agrees_with_radiance() {
    let Some(rad) = common::radiance("query_xml_agrees_with_radiance") else {
        return;
    };
    let Some(dir) = common::shared_xml("query_xml_agrees_with_radiance") else {
        return;
    };
    let script = r#"
import sys, pyradiance.bsdf as b
sd = b.load_file(sys.argv[1])
for line in sys.stdin:
    f = line.split()
    if len(f) == 4:
        print("%.9e" % b.query(sd, *map(float, f))[1])
"#;
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "xml"))
        .collect();
    files.sort();
    assert!(!files.is_empty());
    // Deterministic pseudo-random pairs over the whole sphere (theta away from exactly 90).
    let mut state = 0x9e3779b97f4a7c15u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut input = String::new();
    for _ in 0..400 {
        let ti = (next() * 2.0 - 1.0).acos().to_degrees().clamp(0.5, 179.5);
        let to = (next() * 2.0 - 1.0).acos().to_degrees().clamp(0.5, 179.5);
        if (ti - 90.0).abs() < 0.5 || (to - 90.0).abs() < 0.5 {
            continue;
        }
        input += &format!("{ti} {} {to} {}\n", next() * 360.0, next() * 360.0);
    }
    for file in files {
        let ours = run_query(&file, &input);
        assert!(
            ours.status.success(),
            "{}: {}",
            file.display(),
            String::from_utf8_lossy(&ours.stderr)
        );
        let mut child = rad
            .python()
            .arg("-c")
            .arg(script)
            .arg(&file)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        child
            .stdin
            .take()
            .unwrap()
            .write_all(input.as_bytes())
            .unwrap();
        let theirs = child.wait_with_output().unwrap();
        assert!(theirs.status.success());
        let a: Vec<f64> = String::from_utf8_lossy(&ours.stdout)
            .lines()
            .map(|l| l.parse().unwrap())
            .collect();
        let b: Vec<f64> = String::from_utf8_lossy(&theirs.stdout)
            .lines()
            .map(|l| l.parse().unwrap())
            .collect();
        assert_eq!(a.len(), b.len(), "{}", file.display());
        let mut worst = 0.0f64;
        for (x, y) in a.iter().zip(&b) {
            let rel = (x - y).abs() / y.abs().max(1e-6);
            worst = worst.max(rel);
        }
        println!(
            "{}: {} pairs, worst relative difference {worst:.2e}",
            file.display(),
            a.len()
        );
        assert!(
            worst <= 1e-3,
            "{}: worst relative difference {worst}",
            file.display()
        );
    }
}

/// `goniod info` on RADIANCE's saw-tooth file reproduces RADIANCE's own checkBSDF figures.
#[test]
fn info_matches_checkbsdf_on_sawtooth() {
    let Some(dir) = common::shared_xml("info_matches_checkbsdf_on_sawtooth") else {
        return;
    };
    let out = Command::new(common::goniod_bin())
        .args(["info", "--json"])
        .arg(dir.join("sawtooth-klems.xml"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["representation"].as_str().unwrap().contains("Klems"));
    let r = v["normal_incidence"][0]["reflectance"].as_f64().unwrap();
    assert!((r - 0.62).abs() < 0.01, "R at normal {r}");
    let max = v["health"]["sides"][0]["max_total"].as_f64().unwrap();
    assert!((max - 0.699).abs() < 0.001, "max total {max}");
    let avg = v["health"]["reflection_front"]["avg_pct"].as_f64().unwrap();
    assert!((avg - 5.6).abs() < 0.05, "reciprocity avg {avg}");
}
