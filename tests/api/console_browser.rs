//! The operator console in a real browser: runs `tests/browser/console.test.mjs` (node,
//! playwright-core, Debian's headless Chromium) against a real `goniod serve` with the simulated
//! pgII, so `cargo test` covers the page end to end: a scan started from the form and followed
//! to done, a Walter job, its result and XML download, a comparison with its verdicts, the
//! kept-XML notice and every candidate's model file as a download, the model of a relatively
//! calibrated (imported raw) scan in relative units, a rejected plan, a lost device, axe-core
//! and console errors. Screenshots of every step land in `target/screenshots/`.
//!
//! Needs `node`, `tests/browser/node_modules` (`npm ci --prefix tests/browser`) and
//! `/usr/bin/chromium` (or `CHROMIUM`). Without them it prints `SKIPPED ...` and passes, unless
//! `REQUIRE_BROWSER=1` (set by `.ci/run`), which turns a missing prerequisite into a failure.

use crate::common;
use crate::raw_support;

use common::Daemon;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const TEST: &str = "console_browser";
/// The script's own timeout is 240 s; this is the outer bound if node hangs.
const LIMIT: Duration = Duration::from_secs(300);

fn skip_or_fail(why: &str) {
    if std::env::var("REQUIRE_BROWSER").is_ok_and(|v| v == "1") {
        panic!("{TEST}: REQUIRE_BROWSER=1 but {why}");
    }
    eprintln!("SKIPPED {TEST}: {why}");
    println!("SKIPPED {TEST}: {why}");
}

/// `node` from `NODE` or the PATH.
fn find_node() -> Option<PathBuf> {
    if let Ok(p) = std::env::var("NODE") {
        return Some(PathBuf::from(p)).filter(|p| p.is_file());
    }
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join("node"))
        .find(|p| p.is_file())
}

fn read_all(mut r: impl Read + Send + 'static) -> std::thread::JoinHandle<String> {
    std::thread::spawn(move || {
        let mut s = String::new();
        let _ = r.read_to_string(&mut s);
        s
    })
}

/// Stops the daemon with SIGTERM and waits (bounded) for it, so it stops its gonio-sim child:
/// the SIGKILL of `Daemon`'s drop would leave the simulator running, holding the test's output
/// pipe open.
fn stop_gracefully(d: &mut Daemon) {
    let _ = Command::new("kill")
        .arg("-TERM")
        .arg(d.child.id().to_string())
        .status();
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(15) {
        if let Ok(Some(_)) = d.child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn console_end_to_end_in_chromium() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let browser_dir = root.join("tests").join("browser");
    let Some(node) = find_node() else {
        return skip_or_fail("node is not on the PATH (install nodejs)");
    };
    if !browser_dir
        .join("node_modules")
        .join("playwright-core")
        .is_dir()
        || !browser_dir.join("node_modules").join("axe-core").is_dir()
    {
        return skip_or_fail(
            "tests/browser/node_modules is missing: run `npm ci --prefix tests/browser`",
        );
    }
    let chromium =
        PathBuf::from(std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into()));
    if !chromium.is_file() {
        return skip_or_fail(&format!(
            "{} not found (apt-get install chromium)",
            chromium.display()
        ));
    }

    // A raw Mountain export imported with `--relative` before the daemon starts (scan 1): the
    // page must say "relative units" for the model made from it.
    let dir = common::tempdir();
    let raw = raw_support::write_raw(
        dir.path(),
        "paper.txt",
        &raw_support::walter_paper(),
        30.0,
        &raw_support::Sampling::coarse(),
        41,
        None,
    );
    let o = Command::new(common::goniod_bin())
        .current_dir(dir.path())
        .arg("import")
        .arg(&raw.path)
        .args(["--material", "relative paper", "--relative"])
        .output()
        .expect("run goniod import");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // With a token, so the page's token handling is part of the run.
    const TOKEN: &str = "console-test-token";
    let mut daemon = Daemon::start_in(dir, &[("GONIOD_API__TOKEN", TOKEN)]);
    let shots = root.join("target").join("screenshots");
    // Only this run's screenshots, so the count below means something.
    if let Ok(d) = std::fs::read_dir(&shots) {
        for e in d.flatten() {
            if e.path().extension().is_some_and(|x| x == "png") {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    let started = Instant::now();
    let mut child = Command::new(&node)
        .arg(browser_dir.join("console.test.mjs"))
        .current_dir(&browser_dir)
        .env("GONIOD_URL", &daemon.base)
        .env("GONIOD_PID", daemon.child.id().to_string())
        .env("SCREENSHOT_DIR", &shots)
        .env("CHROMIUM", &chromium)
        .env("GONIOD_TOKEN", TOKEN)
        .env("GONIOD_RELATIVE_SCAN", "1")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn node");
    let out = read_all(child.stdout.take().expect("stdout"));
    let err = read_all(child.stderr.take().expect("stderr"));
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait for node") {
            break Some(s);
        }
        if started.elapsed() > LIMIT {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let out = out.join().unwrap_or_default();
    let err = err.join().unwrap_or_default();
    stop_gracefully(&mut daemon);
    println!("{out}");
    eprintln!("{err}");
    println!(
        "{TEST}: node finished in {:.1} s; screenshots in {}",
        started.elapsed().as_secs_f64(),
        shots.display()
    );
    match status {
        None => panic!("{TEST}: the browser test did not finish within {LIMIT:?}"),
        Some(s) => assert!(s.success(), "{TEST}: the browser test failed ({s})"),
    }
    let n = std::fs::read_dir(&shots)
        .map(|d| d.flatten().count())
        .unwrap_or(0);
    assert!(
        n >= 8,
        "{TEST}: expected the step screenshots in {}",
        shots.display()
    );
}

/// GET `url` and parse the JSON body.
async fn get_json(c: &reqwest::Client, url: String) -> serde_json::Value {
    c.get(url).send().await.unwrap().json().await.unwrap()
}

/// The endpoints the console added, over HTTP on a real daemon: the samples of a measured scan
/// page by segment (`since`/`next`/`more`) and add up to the scan's count; pasted plan text
/// parses as the CLI parses it; the page and its modules are served with their types.
#[test]
fn console_endpoints_on_a_daemon() {
    use serde_json::{json, Value};
    let mut d = Daemon::start(&[]);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let c = reqwest::Client::new();
        let page = c.get(d.url("/")).send().await.unwrap();
        assert_eq!(page.status(), 200);
        assert!(page.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/html"));
        let html = page.text().await.unwrap();
        assert!(html.contains("<script type=\"module\" src=\"app.js\">"));
        let js = c.get(d.url("/live.js")).send().await.unwrap();
        assert!(js.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/javascript"));
        let r = c.get(d.url("/..%2fCargo.toml")).send().await.unwrap();
        assert_eq!(r.status(), 404);
        // The console's own endpoints are documented like the others.
        let doc = get_json(&c, d.url("/api/openapi.json")).await;
        assert!(doc["paths"]["/api/scans/{id}/samples"]["get"].is_object());
        assert!(doc["paths"]["/api/plans/parse"]["post"].is_object());
        assert!(doc["components"]["schemas"]["SamplesPage"].is_object());

        // Plan text: TOML in, the JSON plan out; a syntax error names the line.
        let toml = "hemispheres = [\"reflection\"]\npath_spacing_deg = 6.0\nstep_deg = 0.5\n\
                    [incident]\ntheta = [0.0, 30.0]\nphi = [0.0]\n";
        let r = c
            .post(d.url("/api/plans/parse"))
            .header("content-type", "text/plain")
            .body(toml)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        let plan: Value = r.json().await.unwrap();
        assert_eq!(plan["incident"]["theta"], json!([0.0, 30.0]));
        let r = c
            .post(d.url("/api/plans/parse?format=toml"))
            .header("content-type", "text/plain")
            .body("step_deg = \n")
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 422);
        let e: Value = r.json().await.unwrap();
        assert!(e["message"].as_str().unwrap().contains("line 1"), "{e}");

        // Measure the parsed plan, then read its samples one segment per page.
        let r = c
            .post(d.url("/api/scans"))
            .json(&json!({"material": "samples endpoint", "plan": plan}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 201);
        let id = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
        let start = Instant::now();
        let scan = loop {
            let s = get_json(&c, d.url(&format!("/api/scans/{id}"))).await;
            if s["state"] == "done" {
                break s;
            }
            assert!(
                start.elapsed() < Duration::from_secs(120),
                "scan not done: {s}"
            );
            tokio::time::sleep(Duration::from_millis(200)).await;
        };
        let done = scan["progress"]["done"].as_u64().unwrap();
        let all = get_json(&c, d.url(&format!("/api/scans/{id}/samples"))).await;
        let segs = all["segments"].as_array().unwrap();
        assert!(segs.len() > 2, "{} segments", segs.len());
        assert_eq!(all["more"], false);
        let count = |v: &Value| -> u64 {
            v["segments"]
                .as_array()
                .unwrap()
                .iter()
                .map(|s| {
                    let n = s["theta"].as_array().unwrap().len();
                    assert_eq!(s["phi"].as_array().unwrap().len(), n);
                    assert_eq!(s["bsdf"].as_array().unwrap().len(), n);
                    n as u64
                })
                .sum()
        };
        let total = count(&all);
        // Blind samples (none in reflection away from retro-reflection) are the only ones left out.
        assert!(total <= done && total * 10 >= done * 9, "{total} of {done}");
        let blocks: std::collections::BTreeSet<u64> =
            segs.iter().map(|s| s["block"].as_u64().unwrap()).collect();
        assert_eq!(blocks.len(), 2);
        for s in segs {
            assert_eq!(s["hemisphere"], "reflection");
            for t in s["theta"].as_array().unwrap() {
                let t = t.as_f64().unwrap();
                assert!((0.0..90.0).contains(&t), "theta_out {t}");
            }
        }
        // Paging: max=1 gives one whole segment a page, in order, and the same samples.
        let mut since = 0u64;
        let mut paged = 0u64;
        let mut pages = 0;
        loop {
            let url = d.url(&format!("/api/scans/{id}/samples?since={since}&max=1"));
            let p = get_json(&c, url).await;
            let segs_p = p["segments"].as_array().unwrap();
            assert!(segs_p.len() <= 1, "max=1 still returns one whole segment");
            if let Some(s) = segs_p.first() {
                assert_eq!(s["seg"], segs[pages]["seg"]);
                assert_eq!(p["next"].as_u64().unwrap(), s["seg"].as_u64().unwrap() + 1);
            }
            paged += count(&p);
            pages += 1;
            since = p["next"].as_u64().unwrap();
            if p["more"] == false {
                break;
            }
            assert!(pages <= segs.len(), "paging does not end");
        }
        assert_eq!(pages, segs.len());
        assert_eq!(paged, total);
        // Past the end: nothing, and `next` stays.
        let p = get_json(&c, d.url(&format!("/api/scans/{id}/samples?since={since}"))).await;
        assert_eq!(p["segments"], json!([]));
        assert_eq!(p["next"].as_u64().unwrap(), since);
        let r = c.get(d.url("/api/scans/999/samples")).send().await.unwrap();
        assert_eq!(r.status(), 404);
        let r = c
            .get(d.url(&format!("/api/scans/{id}/samples?since=-1")))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 400);
    });
    stop_gracefully(&mut d);
}
