//! The operator console in a real browser: runs `tests/browser/console.test.mjs` (node,
//! playwright-core, Debian's headless Chromium) against a real `goniod serve` with the simulated
//! pgII, so `cargo test` covers the page end to end: a scan started from the form and followed
//! to done, a Walter job, its result and XML download, a rejected plan, a lost device, axe-core
//! and console errors. Screenshots of every step land in `target/screenshots/`.
//!
//! Needs `node`, `tests/browser/node_modules` (`npm ci --prefix tests/browser`) and
//! `/usr/bin/chromium` (or `CHROMIUM`). Without them it prints `SKIPPED ...` and passes, unless
//! `REQUIRE_BROWSER=1` (set by `.ci/run`), which turns a missing prerequisite into a failure.

mod common;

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

    let daemon = Daemon::start(&[]);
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
