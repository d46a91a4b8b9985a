//! A type error inside a plan's `incident` list names its leaf field, through every door a
//! plan comes in by: `goniod plan check` on TOML and JSON files, and a real daemon's
//! `POST /api/plans/check`, `POST /api/scans` and `POST /api/plans/parse`.

use crate::common;

use common::Daemon;
use serde_json::{json, Value};
use std::process::Command;

const HEAD: &str = "hemispheres = [\"reflection\"]\npath_spacing_deg = 6.0\nstep_deg = 0.5\n";

/// Three listed directions, the third with a text theta (on line 11).
fn toml_list() -> String {
    format!(
        "{HEAD}[[incident]]\ntheta = 0.0\nphi = 0.0\n[[incident]]\ntheta = 10.0\nphi = 0.0\n\
         [[incident]]\ntheta = \"steep\"\nphi = 0.0\n"
    )
}

fn json_plan(incident: Value) -> Value {
    json!({"incident": incident, "hemispheres": ["reflection"], "path_spacing_deg": 6,
        "step_deg": 0.5})
}

fn plan_check(path: &std::path::Path) -> String {
    let o = Command::new(common::goniod_bin())
        .args(["plan", "check"])
        .arg(path)
        .output()
        .unwrap();
    assert!(
        !o.status.success(),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn plan_check_names_the_leaf_in_toml_and_json() {
    let dir = common::tempdir();
    let p = dir.path().join("list.toml");
    std::fs::write(&p, toml_list()).unwrap();
    let err = plan_check(&p);
    assert!(
        err.contains("list.toml: not a valid TOML scan plan: incident[2].theta: "),
        "{err}"
    );
    assert!(
        err.contains("line 11") && err.contains("\"steep\""),
        "{err}"
    );
    // Printed once.
    assert_eq!(err.matches("incident[2].theta").count(), 1, "{err}");

    let p = dir.path().join("grid.toml");
    std::fs::write(
        &p,
        format!("{HEAD}[incident]\ntheta = [0.0, 30.0]\nphi = [0.0, \"east\"]\n"),
    )
    .unwrap();
    assert!(plan_check(&p).contains("incident.phi[1]: "));

    let p = dir.path().join("list.json");
    let plan = json_plan(json!([{"theta": 0, "phi": 0}, {"theta": 10, "phi": 0},
        {"theta": "steep", "phi": 0}]));
    std::fs::write(&p, plan.to_string()).unwrap();
    let err = plan_check(&p);
    assert!(
        err.contains("list.json: not a valid JSON scan plan: incident[2].theta: "),
        "{err}"
    );
}

#[test]
fn the_api_names_the_leaf_as_the_field() {
    let d = Daemon::start(&[]);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let c = reqwest::Client::new();
        let refused = |r: reqwest::Response| async move {
            assert_eq!(r.status(), 422);
            r.json::<Value>().await.unwrap()
        };
        let bad_list = json_plan(json!([{"theta": 0, "phi": 0}, {"theta": 10, "phi": 0},
            {"theta": "steep", "phi": 0}]));
        let e = refused(
            c.post(d.url("/api/plans/check"))
                .json(&bad_list)
                .send()
                .await
                .unwrap(),
        )
        .await;
        assert_eq!(e["field"], "incident[2].theta", "{e}");
        let bad_grid = json_plan(json!({"theta": [0, 30], "phi": [0, "east"]}));
        let e = refused(
            c.post(d.url("/api/scans"))
                .json(&json!({"material": "m", "plan": bad_grid}))
                .send()
                .await
                .unwrap(),
        )
        .await;
        assert_eq!(e["field"], "plan.incident.phi[1]", "{e}");
        let e = refused(
            c.post(d.url("/api/plans/parse"))
                .header("content-type", "text/plain")
                .body(toml_list())
                .send()
                .await
                .unwrap(),
        )
        .await;
        assert_eq!(e["field"], "incident[2].theta", "{e}");
        assert!(e["message"].as_str().unwrap().contains("line 11"), "{e}");
    });
}
