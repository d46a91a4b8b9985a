//! `goniod score TRUTH MODEL --incident ...` prints exactly the four truth metrics.

use crate::common;

use std::path::Path;
use std::process::Command;

fn walter_json(dir: &Path, name: &str, kd: f64) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(
        &p,
        format!(
            r#"{{"kd": {kd}, "ksr": 0.8, "f0r": 0.05, "alpha_r": 0.2, "kst": 0.6, "eta_i": 1.0,
                "eta_o": 1.5, "f0t": 0.04, "alpha_t": 0.25}}"#
        ),
    )
    .unwrap();
    p
}

fn score(args: &[&std::ffi::OsStr]) -> std::process::Output {
    Command::new(common::goniod_bin())
        .arg("score")
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn identical_models_score_zero_with_exact_keys() {
    let dir = common::tempdir();
    let a = walter_json(dir.path(), "a.json", 0.1);
    let o = score(&[
        a.as_os_str(),
        a.as_os_str(),
        "--incident".as_ref(),
        "0,0;30,0;150,90".as_ref(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let mut keys: Vec<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    keys.sort();
    assert_eq!(
        keys,
        [
            "hemi_abs_err_max",
            "hemi_abs_err_mean",
            "log_rms",
            "rel_rms"
        ]
    );
    for k in keys {
        assert_eq!(v[k], 0.0);
    }
}

#[test]
fn different_models_and_a_simulator_material() {
    let dir = common::tempdir();
    let a = walter_json(dir.path(), "a.json", 0.1);
    let b = walter_json(dir.path(), "b.json", 0.2);
    let o = score(&[
        a.as_os_str(),
        b.as_os_str(),
        "--grid".as_ref(),
        "16".as_ref(),
    ]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    common::assert_numbers_for_people(&String::from_utf8_lossy(&o.stdout));
    assert!(v["rel_rms"].as_f64().unwrap() > 0.0);
    // kd differs by 0.1: hemispherical reflectance differs by exactly 0.1 everywhere.
    let h = v["hemi_abs_err_max"].as_f64().unwrap();
    assert!((h - 0.1).abs() < 1e-9, "{h}");

    // Simulator materials as truth: files, composite ones included, and preset names.
    let sim = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/materials");
    for m in [
        "frosted-glass.toml",
        "clear-glass.toml",
        "redirecting-film.toml",
    ] {
        let o = score(&[
            sim.join(m).as_os_str(),
            a.as_os_str(),
            "--grid".as_ref(),
            "16".as_ref(),
        ]);
        assert!(
            o.status.success(),
            "{m}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let o = score(&[
        "mirror".as_ref(),
        a.as_os_str(),
        "--grid".as_ref(),
        "16".as_ref(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = score(&["velvet".as_ref(), a.as_os_str()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("velvet") && err.contains("frosted-glass"),
        "{err}"
    );
}

#[test]
fn bad_incident_is_named() {
    let dir = common::tempdir();
    let a = walter_json(dir.path(), "a.json", 0.1);
    let o = score(&[
        a.as_os_str(),
        a.as_os_str(),
        "--incident".as_ref(),
        "0,0;30,x".as_ref(),
    ]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("item 2") && e.contains("phi"), "{e}");
    let o = score(&[
        a.as_os_str(),
        a.as_os_str(),
        "--incident".as_ref(),
        "90,0".as_ref(),
    ]);
    assert!(!o.status.success());
}
