//! A running job's stage and fraction over REST, and a compare job's candidate model files as
//! downloads, on a real `goniod serve` (loopback, simulated pgII): a scan measured through the
//! API, a compare job on it followed by polling `GET /api/jobs/{id}` until it ends, then every
//! candidate's `models/` file fetched from the job's report.
//!
//! No timing assertions: the poll loop only records what it sees, and its bound is generous.

use crate::common;

use common::Daemon;
use serde_json::{json, Value};
use std::time::{Duration, Instant};

async fn get_json(c: &reqwest::Client, url: String) -> Value {
    let r = c.get(&url).send().await.unwrap();
    assert_eq!(r.status(), 200, "{url}");
    r.json().await.unwrap()
}

on_both_databases!(a_compare_job_shows_its_stages_and_serves_its_model_files);

fn a_compare_job_shows_its_stages_and_serves_its_model_files(db: common::TestDb) {
    let d = Daemon::start_on(&db, &[]);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let c = reqwest::Client::new();
        // The OpenAPI document describes the stage of a job.
        let doc = get_json(&c, d.url("/api/openapi.json")).await;
        let schemas = &doc["components"]["schemas"];
        assert!(
            schemas["JobView"]["properties"]["stage"].is_object(),
            "{}",
            schemas["JobView"]
        );
        for key in ["name", "detail", "seconds"] {
            assert!(
                schemas["JobStage"]["properties"][key].is_object(),
                "JobStage.{key}: {}",
                schemas["JobStage"]
            );
        }

        // Four incidences, so the comparison also leaves the two interior ones out in turn.
        let plan = json!({"incident": {"theta": [0, 20, 40, 60], "phi": [0]},
            "hemispheres": ["reflection", "transmission"], "path_spacing_deg": 6, "step_deg": 0.5});
        let r = c
            .post(d.url("/api/scans"))
            .json(&json!({"material": "job progress", "plan": plan}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 201);
        let scan = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
        let start = Instant::now();
        loop {
            let s = get_json(&c, d.url(&format!("/api/scans/{scan}"))).await;
            if s["state"] == "done" {
                break;
            }
            assert!(
                start.elapsed() < Duration::from_secs(300),
                "scan not done: {s}"
            );
            tokio::time::sleep(Duration::from_millis(200)).await;
        }

        let r = c
            .post(d.url("/api/jobs"))
            .json(&json!({"scan": scan, "kind": "compare", "options": {"quick": true}}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 201);
        let job = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
        let queued = get_json(&c, d.url(&format!("/api/jobs/{job}"))).await;
        if queued["state"] == "queued" {
            assert!(queued["stage"].is_null(), "{queued}");
        }

        // Poll until the job ends, keeping every running view.
        let mut running: Vec<Value> = Vec::new();
        let start = Instant::now();
        let end = loop {
            let j = get_json(&c, d.url(&format!("/api/jobs/{job}"))).await;
            match j["state"].as_str() {
                Some("done") | Some("failed") => break j,
                Some("running") => running.push(j),
                _ => {}
            }
            assert!(
                start.elapsed() < Duration::from_secs(600),
                "job not done: {:?}",
                running.last()
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        assert_eq!(end["state"], "done", "{end}");
        assert_eq!(end["progress"], 1.0, "{end}");
        assert!(end["stage"].is_null(), "a done job has no stage: {end}");

        let staged: Vec<&Value> = running.iter().filter(|j| !j["stage"].is_null()).collect();
        assert!(!staged.is_empty(), "no running view had a stage");
        let mut names: Vec<&str> = Vec::new();
        for j in &staged {
            let s = &j["stage"];
            let name = s["name"].as_str().unwrap_or_else(|| panic!("{j}"));
            assert!(!name.is_empty(), "{j}");
            assert!(s["seconds"].as_f64().is_some_and(|x| x >= 0.0), "{j}");
            if names.last() != Some(&name) {
                names.push(name);
            }
        }
        assert!(
            names.len() >= 2,
            "the stage never changed while the job ran: {names:?}"
        );
        // The comparison builds its candidates one by one, each a stage of its own.
        assert!(
            names.iter().any(|n| n.starts_with("building ")),
            "{names:?}"
        );
        let fractions: Vec<f64> = running
            .iter()
            .map(|j| j["progress"].as_f64().unwrap())
            .collect();
        for w in fractions.windows(2) {
            assert!(w[1] >= w[0], "progress went back: {fractions:?}");
        }
        assert!(
            fractions.first() < fractions.last(),
            "the fraction never moved: {fractions:?}"
        );

        // Every candidate's model file is in the report and downloads under its own name.
        let idx = get_json(&c, d.url(&format!("/api/jobs/{job}/report"))).await;
        let files = idx["files"].as_array().unwrap();
        let cands = idx["comparison"]["candidates"].as_array().unwrap();
        assert!(cands.len() >= 2, "{idx}");
        for cand in cands {
            let file = cand["file"].as_str().unwrap();
            assert!(file.starts_with("models/"), "{cand}");
            let entry = files
                .iter()
                .find(|f| f["name"] == file)
                .unwrap_or_else(|| panic!("{file} not in the report: {files:?}"));
            let r = c
                .get(d.url(entry["url"].as_str().unwrap()))
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), 200, "{file}");
            let base = file.trim_start_matches("models/");
            assert_eq!(
                r.headers()["content-disposition"],
                format!("attachment; filename=\"{base}\"").as_str()
            );
            let ct = r.headers()["content-type"].to_str().unwrap().to_string();
            let body = r.bytes().await.unwrap();
            assert_eq!(
                body.len() as i64,
                entry["bytes"].as_i64().unwrap(),
                "{file}"
            );
            let text = std::str::from_utf8(&body).unwrap();
            if file.ends_with(".xml") {
                assert_eq!(ct, "application/xml", "{file}");
                assert!(text.contains("<WindowElement"), "{file}");
            } else {
                assert!(ct.starts_with("application/json"), "{file}: {ct}");
                let v: Value = serde_json::from_str(text).unwrap();
                assert!(v.is_object(), "{file}");
            }
        }
        // The kept XML candidate's file is the model's own XML.
        let model = end["model"].as_i64().unwrap();
        let m = get_json(&c, d.url(&format!("/api/models/{model}"))).await;
        let kept = m["metrics"]["xml_candidate"].as_str().unwrap();
        let kept_file = cands
            .iter()
            .find(|x| x["label"] == kept)
            .and_then(|x| x["file"].as_str())
            .unwrap();
        let a = c
            .get(d.url(&format!("/api/jobs/{job}/report/{kept_file}")))
            .send()
            .await
            .unwrap()
            .bytes()
            .await
            .unwrap();
        let b = c
            .get(d.url(&format!("/api/models/{model}/xml")))
            .send()
            .await
            .unwrap()
            .bytes()
            .await
            .unwrap();
        assert_eq!(a, b, "{kept_file} differs from the model's XML");
        let r = c
            .get(d.url(&format!("/api/jobs/{job}/report/models/nope.xml")))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 404);
    });
}
