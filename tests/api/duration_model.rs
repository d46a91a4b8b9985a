//! One duration model: `goniod plan check`, `POST /api/plans/check` and the ETA of a queued
//! scan give the same figure for the same plan and configuration, against a real daemon with
//! the simulated pgII on a pseudo-terminal, and the configured simulator speed is part of it.

use crate::common;

use common::{goniod_bin, Daemon};
use goniod::acquisition::duration::{DurationModel, SEGMENT_HOST_WALL_S};
use goniod::acquisition::kinematics::InstrumentModel;
use goniod::acquisition::plan::{PlanFormat, ScanPlan};
use reqwest::StatusCode;
use serde_json::{json, Value};
use std::path::Path;
use std::process::Command;

/// The console's default plan with a peak patch: two incidences, reflection.
fn plan() -> Value {
    json!({
        "incident": [{"theta": 0, "phi": 0}, {"theta": 30, "phi": 0}],
        "hemispheres": ["reflection"],
        "path_spacing_deg": 6.0,
        "step_deg": 0.5,
        "peak": {"radius_deg": 3.0, "step_deg": 0.25}
    })
}

/// `goniod plan check FILE --json [ARGS]`: exit code and report.
fn cli_check(plan_file: &Path, args: &[&str]) -> (i32, Value) {
    let out = Command::new(goniod_bin())
        .args(["plan", "check"])
        .arg(plan_file)
        .arg("--json")
        .args(args)
        .env_remove("GONIOD_DEVICE__SPEED")
        .output()
        .unwrap();
    let v: Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr)));
    (out.status.code().unwrap_or(-1), v)
}

fn same(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0)
}

on_both_databases!(cli_rest_and_queued_eta_agree_and_follow_the_configured_speed);

fn cli_rest_and_queued_eta_agree_and_follow_the_configured_speed(db: common::TestDb) {
    let dir = common::tempdir();
    let plan_file = dir.path().join("plan.json");
    std::fs::write(&plan_file, plan().to_string()).unwrap();
    let config = dir.path().join("speed3.toml");
    std::fs::write(&config, "[device]\nspeed = 3.0\n").unwrap();

    // Offline, with the default configuration and with speed 3.
    let (code, cli1) = cli_check(&plan_file, &[]);
    assert_eq!(code, 0, "{cli1}");
    let (code, cli3) = cli_check(&plan_file, &["--config", config.to_str().unwrap()]);
    assert_eq!(code, 0, "{cli3}");
    assert_eq!(cli1["clock_factor"], 1.0);
    assert_eq!(cli3["clock_factor"], 3.0);
    assert!(
        cli3["instrument"].as_str().unwrap().contains("gonio-sim"),
        "{cli3}"
    );
    // Speed 3 divides the device's share of the wall time by 3; the host's per-segment time
    // is the same at any speed.
    let p = ScanPlan::parse(&plan().to_string(), PlanFormat::Json, "plan").unwrap();
    let sim = InstrumentModel::simulator();
    let model = DurationModel::new(&sim, 3.0).plan(&p);
    let host = model.segments * SEGMENT_HOST_WALL_S;
    let (d1, d3) = (
        cli1["duration_s"].as_f64().unwrap(),
        cli3["duration_s"].as_f64().unwrap(),
    );
    assert!(same(cli1["device_s"].as_f64().unwrap(), model.device_s));
    assert!(same(cli3["device_s"].as_f64().unwrap(), model.device_s));
    assert!(same(d3, model.wall_s), "{d3} vs {}", model.wall_s);
    assert!(same(d3 - host, (d1 - host) / 3.0), "{d1} {d3} {host}");
    assert!(d3 < d1 / 2.5, "{d1} {d3}");

    // The daemon at speed 3 (the simulator it starts reports its own model).
    let d = Daemon::start_on(&db, &[("GONIOD_DEVICE__SPEED", "3")]);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let c = reqwest::Client::new();
        let r = c
            .post(d.url("/api/plans/check"))
            .json(&plan())
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::OK);
        let rest: Value = r.json().await.unwrap();
        assert_eq!(rest["clock_factor"], 3.0, "{rest}");
        assert!(
            rest["instrument"].as_str().unwrap().contains("pgII-sim"),
            "{rest}"
        );
        for k in ["points", "bytes"] {
            assert_eq!(rest[k], cli3[k], "{k}");
        }
        for k in ["duration_s", "device_s"] {
            let (a, b) = (rest[k].as_f64().unwrap(), cli3[k].as_f64().unwrap());
            assert!(same(a, b), "{k}: REST {a} vs CLI {b}");
        }

        // The first scan runs; the second waits in the queue with the plan's ETA.
        let mut ids = Vec::new();
        for _ in 0..2 {
            let r = c
                .post(d.url("/api/scans"))
                .json(&json!({"material": "m", "plan": plan()}))
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), StatusCode::CREATED);
            ids.push(r.json::<Value>().await.unwrap()["id"].as_i64().unwrap());
        }
        let queued: Value = c
            .get(d.url(&format!("/api/scans/{}", ids[1])))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(queued["state"], "queued", "{queued}");
        let eta = queued["progress"]["eta_s"].as_f64().unwrap();
        let want = rest["duration_s"].as_f64().unwrap();
        assert!(same(eta, want), "queued ETA {eta} vs plan check {want}");
        for id in ids {
            let _ = c
                .post(d.url(&format!("/api/scans/{id}/abort")))
                .json(&json!({}))
                .send()
                .await;
        }
    });
}

/// A plan of many hours and gigabytes passes the check with a warning for each, in the JSON
/// and in the printed report.
#[test]
fn a_huge_plan_gets_warnings_not_violations() {
    let dir = common::tempdir();
    let huge = dir.path().join("huge.json");
    std::fs::write(
        &huge,
        json!({
            "incident": {"theta": [0, 10, 20, 30, 40, 50, 60, 70], "phi": [0, 45, 90, 135]},
            "hemispheres": ["reflection", "transmission"],
            "path_spacing_deg": 1.0,
            "step_deg": 0.04
        })
        .to_string(),
    )
    .unwrap();
    let (code, v) = cli_check(&huge, &[]);
    assert_eq!(code, 0, "{v}");
    assert_eq!(v["violations"], json!([]));
    let fields: Vec<&str> = v["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w["field"].as_str().unwrap())
        .collect();
    assert_eq!(fields, ["duration_s", "bytes"], "{v}");
    assert!(v["duration_s"].as_f64().unwrap() > 8.0 * 3600.0);
    assert!(v["bytes"].as_u64().unwrap() > 1_000_000_000);
    let out = Command::new(goniod_bin())
        .args(["plan", "check"])
        .arg(&huge)
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("warning     duration_s:"), "{text}");
    assert!(text.contains("warning     bytes:"), "{text}");
    assert!(text.contains("violations  none"), "{text}");
}
