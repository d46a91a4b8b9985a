//! The daemon as a client uses it, against a real `goniod serve` on a loopback port with the
//! simulated pgII on a pseudo-terminal: a whole scan followed through `/api/events`, exported
//! and re-imported, a fit job and its model; and hostile input that must leave the database
//! unchanged. Each test runs on SQLite and on PostgreSQL (`on_both_databases!`).

use crate::common;

use common::{Daemon, TestDb};
use futures::StreamExt;
use reqwest::StatusCode;
use serde_json::{json, Value};
use std::time::{Duration, Instant};

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// A small plan: three incidences, reflection, coarse paths, a peak patch.
fn small_plan() -> Value {
    json!({
        "incident": [{"theta": 0, "phi": 0}, {"theta": 20, "phi": 0}, {"theta": 40, "phi": 0}],
        "hemispheres": ["reflection"],
        "path_spacing_deg": 6.0,
        "step_deg": 0.5,
        "peak": {"radius_deg": 3.0, "step_deg": 0.25}
    })
}

/// Reads SSE frames until `pred` holds for a `name` event's JSON data (bounded by `limit`).
async fn wait_event(
    c: &reqwest::Client,
    url: &str,
    name: &str,
    limit: Duration,
    pred: impl Fn(&Value) -> bool,
    started: tokio::sync::oneshot::Sender<()>,
) -> Value {
    let r = c.get(url).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let _ = started.send(());
    let mut stream = r.bytes_stream();
    let mut buf = String::new();
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        let chunk = tokio::time::timeout_at(deadline, stream.next())
            .await
            .unwrap_or_else(|_| panic!("no matching `{name}` event within {limit:?}"));
        let chunk = chunk.expect("event stream ended").unwrap();
        buf.push_str(&String::from_utf8_lossy(&chunk));
        while let Some(end) = buf.find("\n\n") {
            let frame: String = buf.drain(..end + 2).collect();
            let mut ev = "";
            let mut data = String::new();
            for line in frame.lines() {
                if let Some(v) = line.strip_prefix("event:") {
                    ev = v.trim();
                } else if let Some(v) = line.strip_prefix("data:") {
                    data.push_str(v.trim());
                }
            }
            if ev == name {
                if let Ok(v) = serde_json::from_str::<Value>(&data) {
                    if pred(&v) {
                        return v;
                    }
                }
            }
        }
    }
}

/// Polls a job until it is `done` or `failed` (bounded) and returns its last state.
async fn wait_job(c: &reqwest::Client, base: &str, job: i64) -> Value {
    let start = Instant::now();
    loop {
        let j: Value = c
            .get(format!("{base}/api/jobs/{job}"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        if j["state"] == "done" || j["state"] == "failed" {
            return j;
        }
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "job did not finish: {j}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

on_both_databases!(
    scan_follow_export_import_fit,
    hostile_input_gets_4xx_and_changes_nothing,
    job_survives_kill_9
);

fn scan_follow_export_import_fit(db: TestDb) {
    let d = Daemon::start_on(&db, &[]);
    let base = d.base.clone();
    let dir = d.dir.path().to_path_buf();
    rt().block_on(async {
        let c = reqwest::Client::new();
        // The device is the simulator, identified through the driver.
        let dev: Value = c
            .get(format!("{base}/api/device"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(dev["connected"], true, "{dev}");
        assert_eq!(dev["identity"]["model"], "pgII-sim");

        // Dry run first, as the console does.
        let report: Value = c
            .post(format!("{base}/api/plans/check"))
            .json(&small_plan())
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let points = report["points"].as_u64().unwrap();
        assert!(
            points > 100 && report["violations"].as_array().unwrap().is_empty(),
            "{report}"
        );

        // Subscribe before creating, then follow the scan to `done` through events.
        let (tx, rx) = tokio::sync::oneshot::channel();
        let events_url = format!("{base}/api/events");
        let c2 = c.clone();
        let follower = tokio::spawn(async move {
            wait_event(
                &c2,
                &events_url,
                "scan",
                Duration::from_secs(180),
                |v| v["id"] == 1 && v["state"] == "done",
                tx,
            )
            .await
        });
        rx.await.unwrap();
        let r = c
            .post(format!("{base}/api/scans"))
            .json(&json!({"material": "frosted sample A", "plan": small_plan(), "operator": "ci"}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::CREATED);
        let id = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
        assert_eq!(id, 1);
        let done = follower.await.unwrap();
        assert_eq!(
            done["progress"]["done"], done["progress"]["total"],
            "{done}"
        );
        assert_eq!(done["progress"]["total"].as_u64().unwrap(), points);
        let scan: Value = c
            .get(format!("{base}/api/scans/1"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(scan["state"], "done");
        assert_eq!(scan["provenance"]["operator"], "ci");
        assert!(
            scan["provenance"]["device"]["firmware"].is_string(),
            "{scan}"
        );
        // Resuming a done scan is an invalid state change.
        let r = c
            .post(format!("{base}/api/scans/1/resume"))
            .header("content-type", "application/json")
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::CONFLICT);

        // Export as pab-opto files and re-import them into a second database.
        let files: Value = c
            .get(format!("{base}/api/scans/1/files"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let files = files.as_array().unwrap().clone();
        assert_eq!(files.len(), 3, "{files:?}");
        let export_dir = dir.join("export");
        std::fs::create_dir_all(&export_dir).unwrap();
        let mut paths = Vec::new();
        for f in &files {
            let name = f["name"].as_str().unwrap();
            assert!(name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "._-".contains(c)));
            let body = c
                .get(format!("{base}/api/scans/1/files/{name}"))
                .send()
                .await
                .unwrap();
            assert_eq!(body.status(), StatusCode::OK);
            let bytes = body.bytes().await.unwrap();
            assert_eq!(bytes.len() as u64, f["bytes"].as_u64().unwrap());
            let p = export_dir.join(name);
            std::fs::write(&p, &bytes).unwrap();
            paths.push(p);
        }
        let out = std::process::Command::new(common::goniod_bin())
            .arg("import")
            .args(&paths)
            .args(["--material", "reimported", "--database"])
            .arg(dir.join("second.db"))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );

        // A Walter job on the scan; its model has parameters and XML.
        let r = c
            .post(format!("{base}/api/jobs"))
            .json(&json!({"scan": 1, "kind": "walter", "options": {"restarts": 2, "ttree-res": 4}}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::CREATED);
        let job = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
        let job = wait_job(&c, &base, job).await;
        assert_eq!(job["state"], "done", "{job}");
        let model = job["model"].as_i64().unwrap();
        let m: Value = c
            .get(format!("{base}/api/models/{model}"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(m["kind"], "walter");
        assert!(
            m["parameters"]["front"]["alpha_r"].as_f64().unwrap() > 0.0,
            "{m}"
        );
        assert!(m["storage_bytes"].as_i64().unwrap() > 0);
        assert_eq!(m["provenance"]["scans"], json!([1]));
        let xml = c
            .get(format!("{base}/api/models/{model}/xml"))
            .send()
            .await
            .unwrap();
        assert_eq!(xml.status(), StatusCode::OK);
        let text = xml.text().await.unwrap();
        assert!(
            text.contains("TensorTree3"),
            "{}",
            &text[..200.min(text.len())]
        );
        goniod::formats::xml::read(&text, "model.xml").expect("the model's XML reads back");

        // A Ward job on the same scan: a tensor tree with the route's summary.
        let r = c
            .post(format!("{base}/api/jobs"))
            .json(&json!({"scan": 1, "kind": "ward", "options": {"rank": 3, "resolution": 4}}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::CREATED);
        let job = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
        let job = wait_job(&c, &base, job).await;
        assert_eq!(job["state"], "done", "{job}");
        let model = job["model"].as_i64().unwrap();
        let m: Value = c
            .get(format!("{base}/api/models/{model}"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(m["kind"], "ward");
        assert!(m["summary"]["lobes"].as_u64().unwrap() > 0, "{m}");
        let text = c
            .get(format!("{base}/api/models/{model}/xml"))
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap();
        let x =
            goniod::formats::xml::read(&text, "ward.xml").expect("the Ward model's XML reads back");
        use goniod::bsdf::Bsdf;
        let r = x.hemispherical(
            goniod::bsdf::Dir::FRONT_NORMAL,
            goniod::bsdf::Hemisphere::Reflection,
        );
        assert!(r > 0.0 && r < 1.0, "hemispherical reflectance {r}");
    });
}

fn hostile_input_gets_4xx_and_changes_nothing(db: TestDb) {
    let d = Daemon::start_on(&db, &[("GONIOD_API__TOKEN", "tok")]);
    let base = d.base.clone();
    rt().block_on(async {
        let c = reqwest::Client::new();
        let count = |what: &'static str| {
            let c = c.clone();
            let url = format!("{base}/api/{what}");
            async move {
                c.get(url)
                    .send()
                    .await
                    .unwrap()
                    .json::<Vec<Value>>()
                    .await
                    .unwrap()
                    .len()
            }
        };
        let before = (count("scans").await, count("jobs").await);
        let post = |path: &str, body: Vec<u8>, token: Option<&str>| {
            let mut r = c
                .post(format!("{base}{path}"))
                .header("content-type", "application/json")
                .body(body);
            if let Some(t) = token {
                r = r.bearer_auth(t);
            }
            r.send()
        };
        let tok = Some("tok");
        // Malformed JSON.
        let r = post("/api/scans", b"{\"material\": ".to_vec(), tok)
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::BAD_REQUEST);
        let v: Value = r.json().await.unwrap();
        assert_eq!(v["error"], "malformed_json");
        // Wrong types and unknown fields name the field.
        let r = post(
            "/api/scans",
            br#"{"material": 5, "plan": {}}"#.to_vec(),
            tok,
        )
        .await
        .unwrap();
        assert_eq!(r.status(), StatusCode::UNPROCESSABLE_ENTITY);
        let r = post(
            "/api/scans",
            serde_json::to_vec(&json!({"material": "x", "plan": small_plan(), "colour": 1}))
                .unwrap(),
            tok,
        )
        .await
        .unwrap();
        assert_eq!(r.status(), StatusCode::UNPROCESSABLE_ENTITY);
        let v: Value = r.json().await.unwrap();
        assert!(v["message"].as_str().unwrap().contains("colour"), "{v}");
        // An invalid plan is rejected with the field path, before any motion.
        let mut bad = small_plan();
        bad["incident"] = json!([{"theta": 10, "phi": 0}, {"theta": 90, "phi": 0}]);
        let r = post(
            "/api/scans",
            serde_json::to_vec(&json!({"material": "x", "plan": bad})).unwrap(),
            tok,
        )
        .await
        .unwrap();
        assert_eq!(r.status(), StatusCode::UNPROCESSABLE_ENTITY);
        let v: Value = r.json().await.unwrap();
        assert_eq!(v["field"], "plan.incident[1].theta", "{v}");
        // A huge body.
        let huge = format!("{{\"material\": \"{}\"}}", "a".repeat(2 << 20)).into_bytes();
        // (On its own connection: the server closes it without reading the rest of the body.)
        let r = reqwest::Client::new()
            .post(format!("{base}/api/scans"))
            .header("content-type", "application/json")
            .bearer_auth("tok")
            .body(huge)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::PAYLOAD_TOO_LARGE);
        let v: Value = r.json().await.unwrap();
        assert_eq!(v["error"], "payload_too_large");
        // Unknown ids, bad ids and path traversal.
        for path in [
            "/api/scans/999",
            "/api/scans/abc",
            "/api/jobs/7",
            "/api/models/3",
            "/api/models/3/xml",
        ] {
            let r = c.get(format!("{base}{path}")).send().await.unwrap();
            assert_eq!(r.status(), StatusCode::NOT_FOUND, "{path}");
            let v: Value = r.json().await.unwrap();
            assert_eq!(v["error"], "not_found", "{path}");
        }
        for name in ["..%2F..%2Fetc%2Fpasswd", "%2e%2e", ".hidden", "a%20b"] {
            let r = c
                .get(format!("{base}/api/scans/1/files/{name}"))
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), StatusCode::NOT_FOUND, "{name}");
        }
        // Jobs: unknown kind, unknown option, unknown scan.
        for (body, field) in [
            (json!({"scan": 1, "kind": "magic"}), "kind"),
            (
                json!({"scan": 1, "kind": "walter", "options": {"restart": 3}}),
                "options",
            ),
            (json!({"scan": 42, "kind": "walter"}), "scan"),
        ] {
            let r = post("/api/jobs", serde_json::to_vec(&body).unwrap(), tok)
                .await
                .unwrap();
            assert_eq!(r.status(), StatusCode::UNPROCESSABLE_ENTITY, "{body}");
            let v: Value = r.json().await.unwrap();
            assert_eq!(v["field"], field, "{v}");
        }
        // A missing or wrong token.
        let r = post(
            "/api/scans",
            serde_json::to_vec(&json!({"material": "x", "plan": small_plan()})).unwrap(),
            None,
        )
        .await
        .unwrap();
        assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
        let r = post("/api/jobs", b"{}".to_vec(), Some("nope"))
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
        // Nothing was created.
        assert_eq!((count("scans").await, count("jobs").await), before);
    });
}

/// `kill -9` of the daemon while a job runs: at the next start the expired lease is requeued
/// and the job finishes, counted as a second attempt.
fn job_survives_kill_9(db: TestDb) {
    let env = [("GONIOD_JOBS__LEASE_S", "2")];
    let d = Daemon::start_on(&db, &env);
    let base = d.base.clone();
    let runtime = rt();
    let job = runtime.block_on(async {
        let c = reqwest::Client::new();
        let r = c
            .post(format!("{base}/api/scans"))
            .json(&json!({"material": "m", "plan": small_plan()}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::CREATED);
        let start = Instant::now();
        loop {
            let s: Value = c
                .get(format!("{base}/api/scans/1"))
                .send()
                .await
                .unwrap()
                .json()
                .await
                .unwrap();
            if s["state"] == "done" {
                break;
            }
            assert!(
                start.elapsed() < Duration::from_secs(180),
                "scan not done: {s}"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        // A job big enough to be caught running: fine tree, many restarts.
        let r = c
            .post(format!("{base}/api/jobs"))
            .json(
                &json!({"scan": 1, "kind": "walter", "options": {"restarts": 16, "ttree-res": 7}}),
            )
            .send()
            .await
            .unwrap();
        let job = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
        loop {
            let j: Value = c
                .get(format!("{base}/api/jobs/{job}"))
                .send()
                .await
                .unwrap()
                .json()
                .await
                .unwrap();
            if j["state"] == "running" {
                break;
            }
            assert_eq!(j["state"], "queued", "{j}");
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        job
    });
    let dir = d.kill9();
    let d = Daemon::start_in_on(dir, &db, &env);
    let base = d.base.clone();
    runtime.block_on(async {
        let c = reqwest::Client::new();
        let start = Instant::now();
        let j = loop {
            let j: Value = c
                .get(format!("{base}/api/jobs/{job}"))
                .send()
                .await
                .unwrap()
                .json()
                .await
                .unwrap();
            if j["state"] == "done" || j["state"] == "failed" {
                break j;
            }
            assert!(
                start.elapsed() < Duration::from_secs(300),
                "job not finished after restart: {j}"
            );
            tokio::time::sleep(Duration::from_millis(200)).await;
        };
        assert_eq!(j["state"], "done", "{j}");
        assert_eq!(
            j["attempts"], 2,
            "the killed run counts as one attempt: {j}"
        );
        let models: Vec<Value> = c
            .get(format!("{base}/api/models"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(
            models.len(),
            1,
            "exactly one model, no duplicate from the killed run"
        );
    });
}
