//! `goniod plan check` and plan rejection before any motion.

use goniod::acquisition::kinematics::InstrumentModel;
use std::path::{Path, PathBuf};
use std::process::Command;

fn goniod() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_goniod"))
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn check_json(args: &[&str]) -> (i32, serde_json::Value) {
    let out = Command::new(goniod())
        .args(["plan", "check"])
        .args(args)
        .arg("--json")
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr)));
    (out.status.code().unwrap_or(-1), v)
}

const ISSUE: &str = r#"{"incident": [{"theta": 0, "phi": 0}, {"theta": 30, "phi": 0}],
 "hemispheres": ["reflection", "transmission"],
 "path_spacing_deg": 3.0, "step_deg": 0.2, "peak": {"radius_deg": 5.0, "step_deg": 0.1}}"#;

#[test]
fn the_issue_json_and_a_toml_plan_pass() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "issue.json", ISSUE);
    let (code, v) = check_json(&[p.to_str().unwrap()]);
    assert_eq!(code, 0, "{v}");
    assert!(v["points"].as_u64().unwrap() > 100_000);
    assert!(v["duration_s"].as_f64().unwrap() > 100.0);
    assert!(v["bytes"].as_u64().unwrap() > v["points"].as_u64().unwrap() * 30);
    assert_eq!(v["violations"], serde_json::json!([]));

    let null_peak = write(
        dir.path(),
        "nopeak.json",
        &ISSUE.replace(r#"{"radius_deg": 5.0, "step_deg": 0.1}"#, "null"),
    );
    let (code, w) = check_json(&[null_peak.to_str().unwrap()]);
    assert_eq!(code, 0);
    assert!(w["points"].as_u64() < v["points"].as_u64());

    let toml = write(
        dir.path(),
        "grid.toml",
        "hemispheres = [\"reflection\"]\npath_spacing_deg = 5.0\nstep_deg = 0.5\n\
         [incident]\ntheta = [0.0, 45.0]\nphi = [0.0, 90.0]\n",
    );
    let (code, v) = check_json(&[toml.to_str().unwrap()]);
    assert_eq!(code, 0, "{v}");
    // Human-readable form too.
    let out = Command::new(goniod())
        .args(["plan", "check", toml.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stdout).contains("violations  none"));
}

#[test]
fn invalid_plans_get_field_level_errors() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "bad.json",
        r#"{"incident": [{"theta": 10, "phi": 0}, {"theta": 90, "phi": 0}, {"theta": -5, "phi": 370}],
            "hemispheres": [], "path_spacing_deg": 0, "step_deg": 0.2,
            "peak": {"radius_deg": 2, "step_deg": 0}}"#,
    );
    let (code, v) = check_json(&[p.to_str().unwrap()]);
    assert_eq!(code, 1);
    let fields: Vec<&str> = v["violations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x["field"].as_str().unwrap())
        .collect();
    for want in [
        "incident[1].theta",
        "incident[2].theta",
        "incident[2].phi",
        "hemispheres",
        "path_spacing_deg",
        "peak.step_deg",
    ] {
        assert!(fields.contains(&want), "{want} missing from {v}");
    }
    assert!(v["violations"][0]["message"].as_str().unwrap().len() > 5);

    let empty = write(
        dir.path(),
        "empty.toml",
        "incident = []\nhemispheres = [\"reflection\"]\npath_spacing_deg = 3.0\nstep_deg = 0.2\n",
    );
    let (code, v) = check_json(&[empty.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert_eq!(v["violations"][0]["field"], "incident");

    // Beyond the soft limits of a given instrument.
    let mut m = InstrumentModel::nominal();
    m.kinematics.axes[0].max = 60.0; // sample theta
    let model = write(
        dir.path(),
        "model.json",
        &serde_json::to_string(&m).unwrap(),
    );
    let far = write(
        dir.path(),
        "far.json",
        r#"{"incident": [{"theta": 30, "phi": 0}, {"theta": 75, "phi": 0}],
            "hemispheres": ["reflection"], "path_spacing_deg": 3, "step_deg": 0.2}"#,
    );
    let (code, v) = check_json(&[
        far.to_str().unwrap(),
        "--instrument",
        model.to_str().unwrap(),
    ]);
    assert_eq!(code, 1);
    assert_eq!(v["violations"][0]["field"], "incident[1].theta");
    assert!(v["violations"][0]["message"]
        .as_str()
        .unwrap()
        .contains("soft limits"));

    // Syntax errors name the file.
    let broken = write(dir.path(), "broken.json", "{\"incident\": [");
    let out = Command::new(goniod())
        .args(["plan", "check", broken.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("broken.json"));
}

#[test]
fn scan_run_rejects_an_invalid_plan_before_any_motion() {
    let exe = goniod::acquisition::connect::sim_next_to(&goniod());
    assert!(exe.exists(), "gonio-sim not found at {}", exe.display());
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "bad.json",
        r#"{"incident": [{"theta": 90, "phi": 0}], "hemispheres": ["reflection"],
            "path_spacing_deg": 3, "step_deg": 0}"#,
    );
    let db = dir.path().join("g.db");
    let out = Command::new(goniod())
        .args([
            "scan",
            "run",
            p.to_str().unwrap(),
            "--material",
            "m",
            "--database",
        ])
        .arg(&db)
        .args(["--sim", "--sim-arg=--speed=100"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("incident[0].theta") && err.contains("step_deg"),
        "{err}"
    );
    // Nothing was queued, so nothing could have moved.
    let rt = tokio::runtime::Runtime::new().unwrap();
    let n = rt.block_on(async {
        let s = goniod::store::Store::open(&db).await.unwrap();
        s.scans().await.unwrap().len()
    });
    assert_eq!(n, 0);
}
