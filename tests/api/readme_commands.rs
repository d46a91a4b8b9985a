//! The README's quick start, run as written: the shell block after the `quick-start` marker is
//! executed by `bash -e` in a temporary folder laid out like the repository (`config/` and
//! `target/release/` linked to the real ones), so every relative path in it lands in the
//! temporary folder. The one thing added is `GONIOD_DEVICE__SPEED` in the environment (the
//! README names it), so the two-minute check scan runs on the simulated pgII in seconds.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;

fn readme() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md")).unwrap()
}

/// The first fenced `sh` block after the line containing `marker`.
fn block_after(text: &str, marker: &str) -> String {
    let start = text
        .find(marker)
        .unwrap_or_else(|| panic!("no {marker} in README.md"));
    let rest = &text[start..];
    let open = rest
        .find("```sh\n")
        .expect("no ```sh block after the marker")
        + 6;
    let close = rest[open..].find("```").expect("unclosed block") + open;
    rest[open..close].to_string()
}

#[test]
fn the_quick_start_runs_as_written() {
    let script = block_after(&readme(), "<!-- quick-start");
    assert!(script.contains("goniod scan run"), "{script}");
    let bin_dir = PathBuf::from(env!("CARGO_BIN_EXE_goniod"))
        .parent()
        .unwrap()
        .to_path_buf();
    let dir = tempfile::tempdir().unwrap();
    std::os::unix::fs::symlink(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config"),
        dir.path().join("config"),
    )
    .unwrap();
    std::fs::create_dir(dir.path().join("target")).unwrap();
    std::os::unix::fs::symlink(&bin_dir, dir.path().join("target/release")).unwrap();
    let out = Command::new("bash")
        .args(["-euo", "pipefail", "-c", &script])
        .current_dir(dir.path())
        .env("GONIOD_DEVICE__SPEED", "25")
        .env_remove("RUST_BACKTRACE")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "the quick start failed\n--- script\n{script}\n--- stdout\n{stdout}\n--- stderr\n{stderr}"
    );
    // It measured, exported, fitted and described a model.
    assert!(stdout.contains("violations  none"), "{stdout}");
    assert!(stdout.contains("scan 1 done"), "{stdout}");
    let exported = std::fs::read_dir(dir.path().join("quick/scan-1"))
        .unwrap()
        .count();
    assert!(exported >= 2, "{exported} files exported");
    let params: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("quick/params.json")).unwrap(),
    )
    .unwrap();
    assert!(params.is_object(), "{params}");
    assert!(dir.path().join("quick/model.xml").exists());
    // The scan is recorded under the simulated material's name.
    let list = Command::new(env!("CARGO_BIN_EXE_goniod"))
        .args(["scan", "list", "--database"])
        .arg(dir.path().join("quick/goniod.db"))
        .output()
        .unwrap();
    assert!(
        String::from_utf8_lossy(&list.stdout).contains("frosted-glass"),
        "{}",
        String::from_utf8_lossy(&list.stdout)
    );
}

#[test]
fn a_user_error_is_one_line_without_a_backtrace() {
    let dir = tempfile::tempdir().unwrap();
    let plan = dir.path().join("bad.toml");
    std::fs::write(&plan, "hemispheres = [\"reflection\"]\nstep_deg = \n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_goniod"))
        .args(["plan", "check"])
        .arg(&plan)
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.starts_with("error: "), "{err}");
    assert!(err.contains("bad.toml"), "{err}");
    assert!(
        !err.contains("backtrace") && !err.contains("Stack"),
        "{err}"
    );
    assert!(!err.contains("Caused by"), "{err}");
    // The parser's message appears once, not again as the cause.
    let detail = "not a valid TOML scan plan";
    assert_eq!(err.matches(detail).count(), 1, "{err}");
    let first_line_of_cause = err
        .lines()
        .find(|l| l.contains("TOML parse error") || l.contains("expected"))
        .unwrap_or("");
    if !first_line_of_cause.is_empty() {
        assert_eq!(err.matches(first_line_of_cause).count(), 1, "{err}");
    }
}

#[test]
fn status_takes_the_address_as_it_prints_it() {
    // Nothing listens on this port: the refusal must be about the connection, not the syntax.
    let out = Command::new(env!("CARGO_BIN_EXE_goniod"))
        .args(["status", "--address", "http://127.0.0.1:9/api/"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no goniod daemon answers at 127.0.0.1:9"),
        "{err}"
    );
}

#[test]
fn the_api_index_and_status_with_a_url_on_a_running_daemon() {
    let d = common::Daemon::start(&[]);
    // `goniod status --address` takes the URL the daemon announced (and `status` prints).
    let out = Command::new(env!("CARGO_BIN_EXE_goniod"))
        .args(["status", "--address"])
        .arg(format!("{}/api/", d.base))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains(&format!("at {}", d.base)), "{text}");
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let c = reqwest::Client::new();
        for path in ["/api/", "/api"] {
            let r = c.get(d.url(path)).send().await.unwrap();
            assert_eq!(r.status(), reqwest::StatusCode::OK, "{path}");
            let v: serde_json::Value = r.json().await.unwrap();
            assert_eq!(v["openapi"], "/api/openapi.json", "{v}");
            assert_eq!(v["console"], "/", "{v}");
            let ops = v["operations"].as_array().unwrap();
            assert!(ops.iter().any(|o| o["path"] == "/api/plans/check"), "{v}");
        }
        // A browser gets a page with the same links.
        let r = c
            .get(d.url("/api/"))
            .header("Accept", "text/html,application/xhtml+xml")
            .send()
            .await
            .unwrap();
        assert!(r.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/html"));
        let html = r.text().await.unwrap();
        assert!(html.contains("href=\"/api/openapi.json\""), "{html}");
        // The links lead somewhere.
        let doc: serde_json::Value = c
            .get(d.url("/api/openapi.json"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        assert!(doc["components"]["schemas"]["ScanPlan"].is_object());
        let console = c.get(d.url("/")).send().await.unwrap();
        assert_eq!(console.status(), reqwest::StatusCode::OK);
    });
}
