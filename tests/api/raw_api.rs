//! A raw Mountain export imported with `--relative` and seen through the daemon's REST API (a
//! real `goniod serve` on loopback): the scan, its list entry, the model a Walter job makes
//! from it, that model's list entry and its XML all say "relative units"; an absolutely
//! calibrated import of the same file says 1/sr.

use crate::common;
use crate::raw_support;

use common::Daemon;
use goniod::formats::pabopto::calibration::RELATIVE_UNITS;
use raw_support::*;
use serde_json::{json, Value};
use std::time::{Duration, Instant};

on_both_databases!(relative_scans_and_their_models_say_relative_units_over_http);

fn relative_scans_and_their_models_say_relative_units_over_http(db: common::TestDb) {
    let dir = common::tempdir();
    let database = db.locator(dir.path());
    let w = write_raw(
        dir.path(),
        "paper.txt",
        &walter_paper(),
        30.0,
        &Sampling::coarse(),
        41,
        None,
    );
    let f = w.path.to_str().unwrap();
    let import = |extra: &[&str]| {
        let o = std::process::Command::new(common::goniod_bin())
            .current_dir(dir.path())
            .args(["import", f, "--material", "paper", "--database", &database])
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    import(&["--relative"]);
    let scale = (1.0 / (BEAM_UA * APERTURE_SR)).to_string();
    import(&["--scale", &scale, "--again"]);
    let d = Daemon::start_in_on(dir, &db, &[]);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let c = reqwest::Client::new();
        let get = |path: String| {
            let c = c.clone();
            let url = d.url(&path);
            async move {
                let r = c.get(&url).send().await.unwrap();
                assert_eq!(r.status(), 200, "{url}");
                r
            }
        };
        let scan: Value = get("/api/scans/1".into()).await.json().await.unwrap();
        assert_eq!(scan["units"], RELATIVE_UNITS, "{scan}");
        assert_eq!(
            scan["provenance"]["import_calibration"]["kind"], "relative",
            "{scan}"
        );
        let other: Value = get("/api/scans/2".into()).await.json().await.unwrap();
        assert_eq!(other["units"], "1/sr", "{other}");
        assert_eq!(
            other["provenance"]["import_calibration"]["kind"], "scale",
            "{other}"
        );
        let list: Value = get("/api/scans".into()).await.json().await.unwrap();
        let entries = list
            .as_array()
            .or_else(|| list["scans"].as_array())
            .unwrap_or_else(|| panic!("{list}"));
        let units = |id: i64| {
            entries
                .iter()
                .find(|s| s["id"] == id)
                .map(|s| s["units"].clone())
                .unwrap_or_else(|| panic!("scan {id} not listed: {list}"))
        };
        assert_eq!(units(1), RELATIVE_UNITS);
        assert_eq!(units(2), "1/sr");

        // A Walter job on each scan; each model says what its values are in.
        let mut models = Vec::new();
        for scan in [1, 2] {
            let r = c
                .post(d.url("/api/jobs"))
                .json(&json!({"scan": scan, "kind": "walter",
                    "options": {"restarts": 1, "ttree-res": 3}}))
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), 201);
            let job = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
            let start = Instant::now();
            let j = loop {
                let j: Value = get(format!("/api/jobs/{job}")).await.json().await.unwrap();
                if j["state"] == "done" || j["state"] == "failed" {
                    break j;
                }
                // A guard against a hung daemon, not a timing assertion.
                assert!(start.elapsed() < Duration::from_secs(600), "job stuck: {j}");
                tokio::time::sleep(Duration::from_millis(200)).await;
            };
            assert_eq!(j["state"], "done", "{j}");
            models.push(j["model"].as_i64().unwrap_or_else(|| panic!("{j}")));
        }
        for (model, relative) in [(models[0], true), (models[1], false)] {
            let m: Value = get(format!("/api/models/{model}"))
                .await
                .json()
                .await
                .unwrap();
            let xml = get(format!("/api/models/{model}/xml"))
                .await
                .text()
                .await
                .unwrap();
            // Both scans were imported from raw detector values: the job's Walter fit
            // weighs samples by the noise model (`noise_weights` auto), as `fit walter` does.
            assert_eq!(m["parameters"]["noise_weighted"], true, "{m}");
            if relative {
                assert_eq!(m["units"], RELATIVE_UNITS, "{m}");
                assert_eq!(m["parameters"]["units"], RELATIVE_UNITS, "{m}");
                assert!(xml.contains(RELATIVE_UNITS), "the model's XML says so");
            } else {
                assert_eq!(m["units"], "1/sr", "{m}");
                assert!(m["parameters"].get("units").is_none(), "{m}");
                assert!(!xml.contains(RELATIVE_UNITS));
            }
            // The fitted diffuse weight is the calibrated one: relative values are the
            // true DSF times beam x aperture.
            let kd = m["parameters"]["front"]["kd"].as_f64().unwrap();
            let want = walter_paper().front.unwrap().kd
                * if relative { BEAM_UA * APERTURE_SR } else { 1.0 };
            assert!((kd / want - 1.0).abs() < 0.05, "kd {kd} vs {want}");
        }
        let list: Value = get("/api/models".into()).await.json().await.unwrap();
        let listed = list
            .as_array()
            .or_else(|| list["models"].as_array())
            .unwrap_or_else(|| panic!("{list}"));
        for (model, units) in [(models[0], RELATIVE_UNITS), (models[1], "1/sr")] {
            let e = listed
                .iter()
                .find(|m| m["id"] == model)
                .unwrap_or_else(|| panic!("model {model} not listed: {list}"));
            assert_eq!(e["units"], units, "{e}");
        }
    });
}
