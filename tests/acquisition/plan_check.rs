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

/// The example plans shipped in `config/plans/`.
fn example_plans() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/plans");
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml" || e == "json"))
        .collect();
    v.sort();
    v
}

#[test]
fn every_example_plan_passes_plan_check() {
    let plans = example_plans();
    let names: Vec<String> = plans
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    for want in ["check.toml", "isotropic.toml", "anisotropic-film.toml"] {
        assert!(names.iter().any(|n| n == want), "{want} missing: {names:?}");
    }
    for p in &plans {
        let (code, v) = check_json(&[p.to_str().unwrap()]);
        assert_eq!(code, 0, "{}: {v}", p.display());
        assert_eq!(v["violations"], serde_json::json!([]), "{}", p.display());
        assert!(v["points"].as_u64().unwrap() > 0);
        let name = p.file_name().unwrap().to_string_lossy();
        let minutes = v["duration_s"].as_f64().unwrap() / 60.0;
        if name == "check.toml" {
            // The README promises a check scan of about two minutes.
            assert!((1.0..=3.0).contains(&minutes), "check.toml: {minutes} min");
        }
        if name == "anisotropic-film.toml" {
            let dirs = goniod::acquisition::plan::ScanPlan::parse(
                &std::fs::read_to_string(p).unwrap(),
                goniod::acquisition::plan::PlanFormat::Toml,
                "film",
            )
            .unwrap()
            .incident
            .directions();
            let phis: std::collections::BTreeSet<u64> =
                dirs.iter().map(|a| a.phi.to_bits()).collect();
            assert!(
                phis.len() >= 4,
                "an anisotropic plan needs several azimuths"
            );
        }
    }
}

/// Validates `instances` against schema `name` of the OpenAPI document with Python's
/// `jsonschema` (an implementation independent of the code that wrote the schema); `None`
/// when it is not installed.
fn schema_verdicts(name: &str, instances: &[serde_json::Value]) -> Option<Vec<bool>> {
    use std::io::Write;
    use utoipa::OpenApi;
    let doc = serde_json::to_value(goniod::api::ApiDoc::openapi()).unwrap();
    assert_eq!(doc["openapi"].as_str().unwrap().get(..3), Some("3.1"));
    let root = serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$ref": format!("#/components/schemas/{name}"),
        "components": doc["components"],
    });
    let input = serde_json::json!({"schema": root, "instances": instances});
    const SCRIPT: &str = r#"
import json, sys
import jsonschema
d = json.load(sys.stdin)
v = jsonschema.Draft202012Validator(d["schema"])
jsonschema.Draft202012Validator.check_schema(d["schema"])
print(json.dumps([v.is_valid(i) for i in d["instances"]]))
"#;
    // `.ci/run` installs jsonschema into the RADIANCE venv and names that interpreter.
    let python = std::env::var("GONIO_PYTHON").unwrap_or_else(|_| "python3".into());
    let probe = Command::new(&python)
        .args(["-c", "import jsonschema"])
        .output();
    if !probe.is_ok_and(|o| o.status.success()) {
        if std::env::var("REQUIRE_JSONSCHEMA").is_ok_and(|v| v == "1") {
            panic!("REQUIRE_JSONSCHEMA=1 but python3 with the jsonschema module is missing");
        }
        println!("SKIPPED plan schema validation: {python} -c 'import jsonschema' fails");
        eprintln!("SKIPPED plan schema validation: {python} -c 'import jsonschema' fails");
        return None;
    }
    let mut child = Command::new(&python)
        .args(["-c", SCRIPT])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.to_string().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "jsonschema: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(serde_json::from_slice(&out.stdout).unwrap())
}

#[test]
fn the_openapi_plan_schema_accepts_the_examples_and_refuses_unknown_keys() {
    use goniod::acquisition::plan::{PlanFormat, ScanPlan};
    let mut cases: Vec<(String, serde_json::Value)> = Vec::new();
    for p in example_plans() {
        let text = std::fs::read_to_string(&p).unwrap();
        let v: serde_json::Value = toml::from_str(&text).unwrap();
        cases.push((p.display().to_string(), v));
    }
    let base = serde_json::json!({"incident": [{"theta": 0, "phi": 0}],
        "hemispheres": ["reflection"], "path_spacing_deg": 3, "step_deg": 0.5});
    let with = |key: &str, value: serde_json::Value| {
        let mut v = base.clone();
        v[key] = value;
        v
    };
    cases.push(("minimal".into(), base.clone()));
    cases.push((
        "grid".into(),
        with(
            "incident",
            serde_json::json!({"theta": [0, 30], "phi": [0]}),
        ),
    ));
    cases.push(("null peak".into(), with("peak", serde_json::Value::Null)));
    cases.push((
        "fixed range".into(),
        with("detector", serde_json::json!({"range": 3})),
    ));
    let n_good = cases.len();
    cases.push(("unknown key".into(), with("speed", serde_json::json!(2))));
    cases.push((
        "unknown peak key".into(),
        with(
            "peak",
            serde_json::json!({"radius_deg": 5, "step_deg": 0.2, "radius": 1}),
        ),
    ));
    cases.push((
        "unknown detector key".into(),
        with("detector", serde_json::json!({"gain": 2})),
    ));
    cases.push((
        "unknown grid key".into(),
        with(
            "incident",
            serde_json::json!({"theta": [0], "phi": [0], "psi": [0]}),
        ),
    ));
    cases.push((
        "bad hemisphere".into(),
        with("hemispheres", serde_json::json!(["up"])),
    ));
    cases.push((
        "text step".into(),
        with("step_deg", serde_json::json!("fine")),
    ));
    cases.push((
        "bad range".into(),
        with("detector", serde_json::json!({"range": "high"})),
    ));
    let mut missing = base.clone();
    missing.as_object_mut().unwrap().remove("step_deg");
    cases.push(("missing step_deg".into(), missing));
    // The parser itself agrees with every verdict.
    for (i, (name, v)) in cases.iter().enumerate() {
        let parsed = ScanPlan::parse(&v.to_string(), PlanFormat::Json, name);
        assert_eq!(parsed.is_ok(), i < n_good, "{name}: {parsed:?}");
    }
    let instances: Vec<serde_json::Value> = cases.iter().map(|c| c.1.clone()).collect();
    let Some(verdicts) = schema_verdicts("ScanPlan", &instances) else {
        return;
    };
    for (i, ((name, v), ok)) in cases.iter().zip(&verdicts).enumerate() {
        assert_eq!(*ok, i < n_good, "schema verdict on {name}: {v}");
    }
    // A value the parser reads but validation refuses is refused by the schema's ranges too.
    let zero_step = with("step_deg", serde_json::json!(0));
    assert_eq!(schema_verdicts("ScanPlan", &[zero_step]), Some(vec![false]));
}

#[test]
fn the_openapi_job_option_schemas_match_the_parser() {
    let cases = [
        (
            "WalterJobOptions",
            serde_json::json!({"restarts": 2, "ttree_res": 4, "objective": "log"}),
            true,
        ),
        (
            "WalterJobOptions",
            serde_json::json!({"restartz": 2}),
            false,
        ),
        (
            "WalterJobOptions",
            serde_json::json!({"restarts": "two"}),
            false,
        ),
        (
            "WardJobOptions",
            serde_json::json!({"rank": 3, "resolution": "auto", "prune": "none"}),
            true,
        ),
        (
            "WardJobOptions",
            serde_json::json!({"rank": "4", "resolution": 5}),
            true,
        ),
        ("WardJobOptions", serde_json::json!({"ranks": 3}), false),
        ("WardJobOptions", serde_json::json!({"rank": 5}), false),
        (
            "WardJobOptions",
            serde_json::json!({"resolution": 9}),
            false,
        ),
        (
            "CompareJobOptions",
            serde_json::json!({"quick": true, "truth": "frosted-glass", "map_incident": "30,0"}),
            true,
        ),
        (
            "CompareJobOptions",
            serde_json::json!({"quick": "yes"}),
            false,
        ),
    ];
    for (schema, v, ok) in &cases {
        let kind = match *schema {
            "WalterJobOptions" => "walter",
            "WardJobOptions" => "ward",
            _ => "compare",
        };
        let parsed = goniod::jobs::fits::validate_options(kind, v);
        assert_eq!(parsed.is_ok(), *ok, "{kind} {v}: {parsed:?}");
        let Some(verdict) = schema_verdicts(schema, std::slice::from_ref(v)) else {
            return;
        };
        assert_eq!(verdict, vec![*ok], "{schema} on {v}");
    }
}
