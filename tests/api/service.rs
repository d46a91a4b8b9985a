//! The daemon's HTTP surface against a real server on a loopback port: health, OpenAPI,
//! error shapes, body limits and the token rule.

use crate::common;

use common::Daemon;
use reqwest::StatusCode;

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

#[test]
fn health_and_openapi() {
    let d = Daemon::start(&[]);
    rt().block_on(async {
        let c = reqwest::Client::new();
        let r = c.get(d.url("/api/health")).send().await.unwrap();
        assert_eq!(r.status(), StatusCode::OK);
        let v: serde_json::Value = r.json().await.unwrap();
        assert_eq!(v["status"], "ok");
        let r = c.get(d.url("/api/openapi.json")).send().await.unwrap();
        assert_eq!(r.status(), StatusCode::OK);
        let v: serde_json::Value = r.json().await.unwrap();
        assert!(v["paths"]["/api/health"].is_object(), "{v}");
        assert!(v["paths"]["/api/events"].is_object(), "{v}");
        let r = c.get(d.url("/api/nope")).send().await.unwrap();
        assert_eq!(r.status(), StatusCode::NOT_FOUND);
        let v: serde_json::Value = r.json().await.unwrap();
        assert_eq!(v["error"], "not_found");
    });
}

#[test]
fn token_guards_mutations_even_on_loopback() {
    let d = Daemon::start(&[("GONIOD_API__TOKEN", "s3cret")]);
    rt().block_on(async {
        let c = reqwest::Client::new();
        // Reads need no token.
        let r = c.get(d.url("/api/health")).send().await.unwrap();
        assert_eq!(r.status(), StatusCode::OK);
        // A mutation without it, or with a wrong one, is refused before routing.
        let r = c.post(d.url("/api/device/home")).send().await.unwrap();
        assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
        let v: serde_json::Value = r.json().await.unwrap();
        assert_eq!(v["error"], "unauthorized");
        let r = c
            .post(d.url("/api/device/home"))
            .bearer_auth("wrong")
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    });
}

#[test]
fn start_up_refuses_unsafe_or_invalid_config() {
    let out = std::process::Command::new(common::goniod_bin())
        .arg("serve")
        .env("GONIOD_LISTEN", "0.0.0.0:0")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("listen") && err.contains("token"), "{err}");
    let out = std::process::Command::new(common::goniod_bin())
        .arg("serve")
        .env("GONIOD_JOBS__WORKERS", "many")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr).to_lowercase();
    assert!(err.contains("jobs.workers"), "{err}");
}
