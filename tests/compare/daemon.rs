//! The `compare` job kind over the real daemon on loopback: a scan imported from pab-opto
//! files, a compare job, and its report (index, tables and charts) fetched over HTTP.

use crate::common;
use crate::compare_support;

use common::Daemon;
use compare_support::{files, parse_svg};
use serde_json::{json, Value};
use std::time::{Duration, Instant};

#[test]
fn compare_job_report_is_served() {
    let dir = common::tempdir();
    let data = dir.path().join("in");
    std::fs::create_dir_all(&data).unwrap();
    let paths = files(&data);
    let o = std::process::Command::new(common::goniod_bin())
        .current_dir(dir.path())
        .arg("import")
        .args(&paths)
        .args(["--material", "frosted"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let d = Daemon::start_in(dir, &[]);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let c = reqwest::Client::new();
        let r = c
            .post(d.url("/api/jobs"))
            .json(&json!({"scan": 1, "kind": "compare", "options": {"candidates": "walter-nope"}}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 422, "bad candidates are refused at submission");
        let r = c
            .post(d.url("/api/jobs"))
            .json(&json!({"scan": 1, "kind": "compare", "options": {
                "quick": true, "truth": "frosted-glass",
                "candidates": "walter-params,ward-tt3-g4"}}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 201);
        let job = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
        let r = c
            .get(d.url(&format!("/api/jobs/{job}/report")))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 404, "no report before the job is done");
        let start = Instant::now();
        let j = loop {
            let j: Value = c
                .get(d.url(&format!("/api/jobs/{job}")))
                .send()
                .await
                .unwrap()
                .json()
                .await
                .unwrap();
            if j["state"] == "done" || j["state"] == "failed" {
                break j;
            }
            assert!(start.elapsed() < Duration::from_secs(300), "job stuck: {j}");
            tokio::time::sleep(Duration::from_millis(200)).await;
        };
        assert_eq!(j["state"], "done", "{j}");

        let idx: Value = c
            .get(d.url(&format!("/api/jobs/{job}/report")))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let cands = idx["comparison"]["candidates"].as_array().unwrap();
        assert_eq!(cands.len(), 2, "{idx}");
        assert_eq!(idx["comparison"]["error_source"], "truth");
        let names: Vec<&str> = idx["files"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f["name"].as_str().unwrap())
            .collect();
        for want in [
            "candidates.json",
            "candidates.csv",
            "candidates.md",
            "error_vs_time.svg",
            "error_vs_storage.svg",
            "per_incident.svg",
            "hemisphere_map.svg",
        ] {
            assert!(names.contains(&want), "{want} missing: {names:?}");
        }
        for f in idx["files"].as_array().unwrap() {
            let name = f["name"].as_str().unwrap();
            if !name.ends_with(".svg") {
                continue;
            }
            let r = c
                .get(d.url(f["url"].as_str().unwrap()))
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), 200);
            assert_eq!(r.headers()["content-type"], "image/svg+xml");
            let svg = r.text().await.unwrap();
            assert_eq!(svg.len() as i64, f["bytes"].as_i64().unwrap());
            let (texts, _) = parse_svg(&svg);
            if name.starts_with("error_vs") {
                for c in cands {
                    let l = c["label"].as_str().unwrap();
                    assert_eq!(texts.iter().filter(|t| *t == l).count(), 1, "{name}: {l}");
                }
            }
        }
        let csv = c
            .get(d.url(&format!("/api/jobs/{job}/report/candidates.csv")))
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap();
        assert!(csv.starts_with("label,"), "{csv}");
        let r = c
            .get(d.url(&format!("/api/jobs/{job}/report/nope.svg")))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 404);

        // The model keeps the most accurate XML; the report files are not in its metrics.
        let model = j["model_id"].as_i64().or(idx["model"].as_i64()).unwrap();
        let m: Value = c
            .get(d.url(&format!("/api/models/{model}")))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert_eq!(m["kind"], "compare");
        assert!(
            m["metrics"].get("report_files").is_none(),
            "{}",
            m["metrics"]
        );
        let r = c
            .get(d.url(&format!("/api/models/{model}/xml")))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        let api: Value = c
            .get(d.url("/api/openapi.json"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert!(api["paths"].get("/api/jobs/{id}/report/{file}").is_some());
    });
}
