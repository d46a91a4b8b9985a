//! The daemon's front door against a real `goniod serve` on a loopback port with the simulated
//! pgII: requests a browser sends cross-site without asking (text/plain, form and multipart
//! POSTs with a foreign `Origin` or `Sec-Fetch-Site`), a foreign `Host` (DNS rebinding), and
//! the JSON shape of every rejection; free-text hygiene; numbered, replayable events; the
//! OpenAPI document's token scheme; and `goniod status` on a database that already holds
//! control characters. The tests that write to the store run on SQLite and on PostgreSQL
//! (`on_both_databases!`); the rest check the HTTP front door alone, which no database changes.

use crate::common;

use common::{Daemon, TestDb};

on_both_databases!(
    cross_site_and_foreign_host_requests_change_nothing,
    names_and_reasons_refuse_control_and_bidi_characters,
    status_escapes_control_characters_an_old_database_holds,
    events_are_numbered_and_replayed_after_last_event_id,
);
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

fn small_plan() -> Value {
    json!({
        "incident": [{"theta": 0, "phi": 0}, {"theta": 30, "phi": 0}],
        "hemispheres": ["reflection"],
        "path_spacing_deg": 8.0,
        "step_deg": 1.0
    })
}

async fn get_json(c: &reqwest::Client, url: String) -> Value {
    c.get(url).send().await.unwrap().json().await.unwrap()
}

/// Asserts an error answer with the JSON error body; returns the body.
async fn json_error(r: reqwest::Response, status: StatusCode, what: &str) -> Value {
    assert_eq!(r.status(), status, "{what}");
    let ct = r
        .headers()
        .get("content-type")
        .map(|v| v.to_str().unwrap().to_string())
        .unwrap_or_default();
    assert!(
        ct.starts_with("application/json"),
        "{what}: content-type {ct:?}"
    );
    let v: Value = r.json().await.unwrap();
    assert!(
        v["error"].is_string() && v["message"].is_string(),
        "{what}: {v}"
    );
    v
}

async fn wait_done(c: &reqwest::Client, base: &str, id: i64) -> Value {
    let start = Instant::now();
    loop {
        let s = get_json(c, format!("{base}/api/scans/{id}")).await;
        if s["state"] == "done" || s["state"] == "aborted" || s["state"] == "failed" {
            return s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(240),
            "scan not finished: {s}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// The three kinds of body a page on another site can POST without a CORS preflight.
fn simple_bodies() -> Vec<(&'static str, Vec<u8>)> {
    vec![
        ("text/plain", b"{\"reason\": \"pwned\"}".to_vec()),
        (
            "application/x-www-form-urlencoded",
            b"reason=pwned&material=x".to_vec(),
        ),
        (
            "multipart/form-data; boundary=XyZ",
            b"--XyZ\r\nContent-Disposition: form-data; name=\"reason\"\r\n\r\npwned\r\n--XyZ--\r\n"
                .to_vec(),
        ),
    ]
}

fn cross_site_and_foreign_host_requests_change_nothing(db: TestDb) {
    let d = Daemon::start_on(&db, &[]);
    let base = d.base.clone();
    let own_host = base.trim_start_matches("http://").to_string();
    let port = own_host.rsplit(':').next().unwrap().to_string();
    rt().block_on(async {
        let c = reqwest::Client::new();
        // A scan of the operator's own, so pause/resume/abort have a target.
        let r = c
            .post(format!("{base}/api/scans"))
            .json(&json!({"material": "own", "plan": small_plan()}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::CREATED);
        let id = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();

        let paths = [
            "/api/device/home".to_string(),
            "/api/device/stop".to_string(),
            format!("/api/scans/{id}/pause"),
            format!("/api/scans/{id}/resume"),
            format!("/api/scans/{id}/abort"),
            "/api/scans".to_string(),
            "/api/jobs".to_string(),
        ];
        // Simple POSTs from another site: refused by Origin or Sec-Fetch-Site (403), and
        // without either header still refused for their content type (415).
        for path in &paths {
            for (ct, body) in simple_bodies() {
                let r = c
                    .post(format!("{base}{path}"))
                    .header("content-type", ct)
                    .header("origin", "http://evil.example")
                    .body(body.clone())
                    .send()
                    .await
                    .unwrap();
                let v = json_error(r, StatusCode::FORBIDDEN, &format!("{path} {ct} Origin")).await;
                assert_eq!(v["error"], "forbidden");
                let r = c
                    .post(format!("{base}{path}"))
                    .header("content-type", ct)
                    .header("sec-fetch-site", "cross-site")
                    .body(body.clone())
                    .send()
                    .await
                    .unwrap();
                json_error(r, StatusCode::FORBIDDEN, &format!("{path} {ct} Sec-Fetch-Site")).await;
                let r = c
                    .post(format!("{base}{path}"))
                    .header("content-type", ct)
                    .body(body)
                    .send()
                    .await
                    .unwrap();
                let v = json_error(r, StatusCode::UNSUPPORTED_MEDIA_TYPE, &format!("{path} {ct}")).await;
                assert_eq!(v["error"], "unsupported_media_type");
            }
            // Even JSON is refused from another origin, or from another origin of the same site.
            for (k, v) in [
                ("origin", "http://evil.example"),
                ("origin", "null"),
                ("sec-fetch-site", "same-site"),
            ] {
                let r = c
                    .post(format!("{base}{path}"))
                    .header("content-type", "application/json")
                    .header(k, v)
                    .body("{}")
                    .send()
                    .await
                    .unwrap();
                json_error(r, StatusCode::FORBIDDEN, &format!("{path} JSON {k}: {v}")).await;
            }
        }
        // A DNS-rebound page: right address, foreign Host. Reads and writes are refused.
        for host in ["evil.example".to_string(), format!("evil.example:{port}")] {
            let r = c
                .get(format!("{base}/api/scans"))
                .header("host", &host)
                .send()
                .await
                .unwrap();
            json_error(r, StatusCode::FORBIDDEN, &format!("GET Host {host}")).await;
            let r = c
                .post(format!("{base}/api/scans"))
                .header("host", &host)
                .json(&json!({"material": "rebound", "plan": small_plan()}))
                .send()
                .await
                .unwrap();
            json_error(r, StatusCode::FORBIDDEN, &format!("POST Host {host}")).await;
        }

        // Nothing changed: the operator's scan measured to the end, never paused or aborted,
        // and it is the only scan; no job was queued.
        let s = wait_done(&c, &base, id).await;
        assert_eq!(s["state"], "done", "{s}");
        let ints = get_json(&c, format!("{base}/api/scans/{id}/interruptions")).await;
        assert_eq!(ints.as_array().unwrap().len(), 0, "{ints}");
        let scans = get_json(&c, format!("{base}/api/scans")).await;
        assert_eq!(scans.as_array().unwrap().len(), 1, "{scans}");
        let jobs = get_json(&c, format!("{base}/api/jobs")).await;
        assert_eq!(jobs.as_array().unwrap().len(), 0, "{jobs}");
        // The idle device does not move for a refused home.
        let before = get_json(&c, format!("{base}/api/device")).await;
        for (ct, body) in simple_bodies() {
            let r = c
                .post(format!("{base}/api/device/home"))
                .header("content-type", ct)
                .header("origin", "http://evil.example")
                .body(body)
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), StatusCode::FORBIDDEN);
        }
        let after = get_json(&c, format!("{base}/api/device")).await;
        assert_eq!(before["positions"], after["positions"]);

        // The operator's own requests, as the console sends them: same origin, JSON type,
        // no body where there is nothing to say; loopback names are the same daemon.
        let r = c
            .post(format!("{base}/api/device/home"))
            .header("content-type", "application/json")
            .header("origin", &base)
            .header("sec-fetch-site", "same-origin")
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::OK, "{:?}", r.text().await);
        let r = c
            .get(format!("{base}/api/health"))
            .header("host", format!("localhost:{port}"))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::OK);
        // Pasted plan text stays text/plain from the page itself.
        let r = c
            .post(format!("{base}/api/plans/parse?format=toml"))
            .header("content-type", "text/plain; charset=utf-8")
            .header("origin", &base)
            .body("hemispheres = [\"reflection\"]\npath_spacing_deg = 6.0\nstep_deg = 0.5\n[[incident]]\ntheta = 0.0\nphi = 0.0\n")
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::OK);
    });
}

#[test]
fn allowed_hosts_extend_the_host_check() {
    let d = Daemon::start(&[("GONIOD_API__ALLOWED_HOSTS", "[\"gonio.lab\"]")]);
    let port = d.base.rsplit(':').next().unwrap().to_string();
    rt().block_on(async {
        let c = reqwest::Client::new();
        let r = c
            .get(d.url("/api/health"))
            .header("host", format!("gonio.lab:{port}"))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::OK);
        let r = c
            .get(d.url("/api/health"))
            .header("host", format!("other.lab:{port}"))
            .send()
            .await
            .unwrap();
        json_error(r, StatusCode::FORBIDDEN, "other.lab").await;
    });
}

#[test]
fn every_rejection_has_the_json_error_body() {
    let d = Daemon::start(&[]);
    let base = d.base.clone();
    rt().block_on(async {
        let c = reqwest::Client::new();
        // Query string: the parameter is named.
        let r = c
            .get(format!("{base}/api/scans/1/samples?max=-1"))
            .send()
            .await
            .unwrap();
        let v = json_error(r, StatusCode::BAD_REQUEST, "?max=-1").await;
        assert_eq!(v["field"], "query.max", "{v}");
        let r = c
            .post(format!("{base}/api/plans/parse?format=yaml&format=toml"))
            .header("content-type", "text/plain")
            .body("x = 1")
            .send()
            .await
            .unwrap();
        let v = json_error(r, StatusCode::BAD_REQUEST, "duplicate query key").await;
        assert_eq!(v["error"], "bad_request", "{v}");
        // Path parameter that is not UTF-8.
        let r = c
            .get(format!("{base}/api/scans/%FF%FE"))
            .send()
            .await
            .unwrap();
        let v = json_error(r, StatusCode::BAD_REQUEST, "bad path").await;
        assert_eq!(v["field"], "path.id", "{v}");
        // 404s, of the API and of the console.
        for p in ["/api/nope", "/api/scans/999", "/nope.js"] {
            let r = c.get(format!("{base}{p}")).send().await.unwrap();
            json_error(r, StatusCode::NOT_FOUND, p).await;
        }
        // 405 keeps its Allow header.
        let r = c
            .get(format!("{base}/api/device/home"))
            .send()
            .await
            .unwrap();
        assert!(r.headers().contains_key("allow"), "{:?}", r.headers());
        let v = json_error(r, StatusCode::METHOD_NOT_ALLOWED, "GET home").await;
        assert_eq!(v["error"], "method_not_allowed");
        let r = c
            .delete(format!("{base}/api/scans"))
            .header("content-type", "application/json")
            .send()
            .await
            .unwrap();
        json_error(r, StatusCode::METHOD_NOT_ALLOWED, "DELETE scans").await;
        // 413 on an endpoint that reads raw bytes (abort), on its own connection.
        let r = reqwest::Client::new()
            .post(format!("{base}/api/scans/1/abort"))
            .header("content-type", "application/json")
            .body(vec![b' '; 2 << 20])
            .send()
            .await
            .unwrap();
        json_error(r, StatusCode::PAYLOAD_TOO_LARGE, "huge abort body").await;
        // 414: a request target over 8 KiB.
        let r = c
            .get(format!("{base}/api/scans?x={}", "a".repeat(9000)))
            .send()
            .await
            .unwrap();
        let v = json_error(r, StatusCode::URI_TOO_LONG, "long URI").await;
        assert_eq!(v["error"], "uri_too_long");
        // 415 on a body-less command.
        let r = c
            .post(format!("{base}/api/device/stop"))
            .send()
            .await
            .unwrap();
        json_error(r, StatusCode::UNSUPPORTED_MEDIA_TYPE, "stop without type").await;
    });
}

fn names_and_reasons_refuse_control_and_bidi_characters(db: TestDb) {
    let d = Daemon::start_on(&db, &[]);
    let base = d.base.clone();
    rt().block_on(async {
        let c = reqwest::Client::new();
        for (body, field) in [
            (
                json!({"material": "a\u{0}b", "plan": small_plan()}),
                "material",
            ),
            (
                json!({"material": "red\u{1b}[31m", "plan": small_plan()}),
                "material",
            ),
            (
                json!({"material": "two\nlines", "plan": small_plan()}),
                "material",
            ),
            (
                json!({"material": "txt\u{202e}gnp", "plan": small_plan()}),
                "material",
            ),
            (
                json!({"material": "ok", "operator": "eve\u{2067}", "plan": small_plan()}),
                "operator",
            ),
            (
                json!({"material": "ok", "operator": "c1\u{9b}2J", "plan": small_plan()}),
                "operator",
            ),
        ] {
            let r = c
                .post(format!("{base}/api/scans"))
                .json(&body)
                .send()
                .await
                .unwrap();
            let v = json_error(r, StatusCode::UNPROCESSABLE_ENTITY, &body.to_string()).await;
            assert_eq!(v["field"], field, "{v}");
        }
        assert_eq!(
            get_json(&c, format!("{base}/api/scans")).await,
            json!([]),
            "nothing stored"
        );
        let r = c
            .post(format!("{base}/api/scans"))
            .json(&json!({"material": "clean", "plan": small_plan()}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::CREATED);
        let id = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
        for reason in ["stop\u{1b}[2J", "rlo\u{202e}", "nul\u{0}"] {
            let r = c
                .post(format!("{base}/api/scans/{id}/abort"))
                .json(&json!({ "reason": reason }))
                .send()
                .await
                .unwrap();
            let v = json_error(r, StatusCode::UNPROCESSABLE_ENTITY, reason).await;
            assert_eq!(v["field"], "reason", "{v}");
        }
        let s = wait_done(&c, &base, id).await;
        assert_eq!(s["state"], "done", "no refused abort took effect: {s}");
    });

    // The command line refuses them too, before touching the database.
    let dir = common::tempdir();
    let f = dir.path().join("x.txt");
    std::fs::write(&f, "#intheta 0\n#inphi 0\n0 0 1\n").unwrap();
    let out = std::process::Command::new(common::goniod_bin())
        .arg("import")
        .arg(&f)
        .args(["--material", "evil\u{1b}[31m", "--database"])
        .arg(dir.path().join("x.db"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--material") && err.contains("U+001B"),
        "{err}"
    );
    assert!(!dir.path().join("x.db").exists(), "nothing created");
}

fn status_escapes_control_characters_an_old_database_holds(db: TestDb) {
    use goniod::store::{NewScan, ScanSource, Store};
    let dir = common::tempdir();
    // PostgreSQL's text holds every character but NUL (SQLite's holds that too).
    let nasty = match db {
        TestDb::Sqlite => "frosted\u{1b}]0;owned\u{7}\u{1b}[2J\u{202e}gnp.exe\u{0}\u{85}",
        TestDb::Postgres(_) => "frosted\u{1b}]0;owned\u{7}\u{1b}[2J\u{202e}gnp.exe\u{85}",
    };
    rt().block_on(async {
        let store = Store::open(db.locator(dir.path())).await.unwrap();
        store
            .create_scan(&NewScan {
                material: nasty.into(),
                source: ScanSource::Import,
                plan_json: "{}".into(),
                state: "done".into(),
                total_samples: 0,
                config_hash: None,
                operator: Some(nasty.into()),
                seed: None,
                instrument: None,
            })
            .await
            .unwrap();
        store.close().await;
    });
    let d = Daemon::start_in_on(dir, &db, &[]);
    let addr = d.base.trim_start_matches("http://").to_string();
    for json in [false, true] {
        let mut cmd = std::process::Command::new(common::goniod_bin());
        cmd.args(["status", "--address", &addr]);
        if json {
            cmd.arg("--json");
        }
        let out = cmd.output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8(out.stdout).unwrap();
        let raw: Vec<char> = text
            .chars()
            .filter(|c| {
                (goniod::text::is_control(*c) && *c != '\n') || goniod::text::is_bidi_control(*c)
            })
            .collect();
        assert!(raw.is_empty(), "raw control characters {raw:?} in {text}");
        if json {
            let v: Value = serde_json::from_str(&text).unwrap();
            assert_eq!(
                v["scans"][0]["material"], nasty,
                "the JSON still means the stored text"
            );
        } else {
            assert!(text.contains("frosted\\x1b]0;owned\\x07"), "{text}");
            let tail = match db {
                TestDb::Sqlite => "\\u{202e}gnp.exe\\x00\\u{85}",
                TestDb::Postgres(_) => "\\u{202e}gnp.exe\\u{85}",
            };
            assert!(text.contains(tail), "{text}");
        }
    }
}

/// Reads SSE frames as (id, event, data) until `n` frames of kind `name` arrived.
async fn frames(
    r: reqwest::Response,
    name: &str,
    n: usize,
    limit: Duration,
) -> Vec<(Option<u64>, String, Value)> {
    let mut stream = r.bytes_stream();
    let mut buf = String::new();
    let mut out = Vec::new();
    let deadline = tokio::time::Instant::now() + limit;
    while out.len() < n {
        let chunk = tokio::time::timeout_at(deadline, stream.next())
            .await
            .unwrap_or_else(|_| panic!("only {} `{name}` events: {out:?}", out.len()))
            .expect("event stream ended")
            .unwrap();
        buf.push_str(&String::from_utf8_lossy(&chunk));
        while let Some(end) = buf.find("\n\n") {
            let frame: String = buf.drain(..end + 2).collect();
            let (mut id, mut ev, mut data) = (None, String::new(), String::new());
            for line in frame.lines() {
                if let Some(v) = line.strip_prefix("id:") {
                    id = v.trim().parse().ok();
                } else if let Some(v) = line.strip_prefix("event:") {
                    ev = v.trim().to_string();
                } else if let Some(v) = line.strip_prefix("data:") {
                    data.push_str(v.trim());
                }
            }
            if ev == name {
                out.push((id, ev, serde_json::from_str(&data).unwrap_or(Value::Null)));
            }
        }
    }
    out
}

fn events_are_numbered_and_replayed_after_last_event_id(db: TestDb) {
    let d = Daemon::start_on(&db, &[]);
    let base = d.base.clone();
    rt().block_on(async {
        let c = reqwest::Client::new();
        // The daemon subscribes the stream before it answers with the headers, so every event
        // published after `send()` returns is on it.
        let sub = c.get(format!("{base}/api/events")).send().await.unwrap();
        assert_eq!(sub.status(), StatusCode::OK);
        let sub = tokio::spawn(frames(sub, "scan", 3, Duration::from_secs(120)));
        for k in 0..3 {
            let r = c
                .post(format!("{base}/api/scans"))
                .json(&json!({"material": format!("m{k}"), "plan": small_plan()}))
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), StatusCode::CREATED);
        }
        let live = sub.await.unwrap();
        let ids: Vec<u64> = live
            .iter()
            .map(|f| f.0.expect("every event has an id"))
            .collect();
        assert!(ids.windows(2).all(|w| w[0] < w[1]), "{ids:?}");
        // A client that saw only the first of them gets the ones after it replayed, in the
        // order the live stream had them.
        let again = c
            .get(format!("{base}/api/events"))
            .header("last-event-id", ids[0].to_string())
            .send()
            .await
            .unwrap();
        let replay = frames(again, "scan", 2, Duration::from_secs(60)).await;
        let replayed: Vec<u64> = replay.iter().filter_map(|f| f.0).collect();
        assert_eq!(replayed, ids[1..], "{replay:?}");
        assert_eq!(replay[0].2, live[1].2);
        // An id this daemon never gave out (or no longer keeps): a reset event.
        let stale = c
            .get(format!("{base}/api/events"))
            .header("last-event-id", "1")
            .send()
            .await
            .unwrap();
        let reset = frames(stale, "reset", 1, Duration::from_secs(60)).await;
        assert_eq!(reset[0].2["reason"], "unknown_last_event_id", "{reset:?}");
        // Job views carry their times.
        let r = c
            .post(format!("{base}/api/jobs"))
            .json(&json!({"scan": 1, "kind": "walter", "options": {"restarts": 1}}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::CREATED);
        let jobs = get_json(&c, format!("{base}/api/jobs")).await;
        let j = &jobs[0];
        assert!(j["created_at"].as_str().unwrap().ends_with('Z'), "{j}");
        assert!(
            j.get("started_at").is_some() && j.get("finished_at").is_some(),
            "{j}"
        );
    });
}

#[test]
fn openapi_declares_the_token_and_the_guard_answers() {
    let d = Daemon::start(&[]);
    rt().block_on(async {
        let c = reqwest::Client::new();
        let doc = get_json(&c, d.url("/api/openapi.json")).await;
        let scheme = &doc["components"]["securitySchemes"][goniod::api::TOKEN_SCHEME];
        assert_eq!(scheme["type"], "http", "{scheme}");
        assert_eq!(scheme["scheme"].as_str().unwrap().to_lowercase(), "bearer");
        for (path, method) in [
            ("/api/scans", "post"),
            ("/api/device/home", "post"),
            ("/api/scans/{id}/abort", "post"),
            ("/api/jobs", "post"),
        ] {
            let op = &doc["paths"][path][method];
            for code in ["401", "403", "415"] {
                assert!(
                    op["responses"][code].is_object(),
                    "{path} {method} {code}: {op}"
                );
            }
            assert!(
                op["security"][0][goniod::api::TOKEN_SCHEME].is_array(),
                "{path}: {op}"
            );
        }
        let get = &doc["paths"]["/api/scans"]["get"];
        assert!(
            get["security"].is_null() && get["responses"]["401"].is_null(),
            "{get}"
        );
        assert!(get["responses"]["403"].is_object());
    });
}

/// Starts `goniod serve` with its stderr on a pipe (not a terminal) and returns the log lines
/// up to the one that reports the listening address.
fn log_until_listening(env: &[(&str, &str)]) -> Vec<String> {
    use std::io::BufRead;
    let dir = common::tempdir();
    let mut cmd = std::process::Command::new(common::goniod_bin());
    cmd.arg("serve")
        .current_dir(dir.path())
        .env("GONIOD_LISTEN", "127.0.0.1:0")
        .env("GONIOD_DEVICE__SPEED", "1000")
        .env_remove("RUST_LOG")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped());
    for (k, v) in env {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut lines = Vec::new();
        for line in std::io::BufReader::new(stderr).lines() {
            let Ok(line) = line else { break };
            let done = line.contains("listening on");
            lines.push(line);
            if done {
                break;
            }
        }
        let _ = tx.send(lines);
    });
    let lines = rx.recv_timeout(Duration::from_secs(60));
    let _ = child.kill();
    let _ = child.wait();
    let lines = lines.expect("the daemon logged its address");
    assert!(lines.last().unwrap().contains("listening on"), "{lines:?}");
    lines
}

#[test]
fn logs_are_plain_off_a_terminal_and_json_on_request() {
    let human = log_until_listening(&[]);
    assert!(
        human.iter().all(|l| !l.contains('\u{1b}')),
        "ANSI escapes in a piped log: {human:?}"
    );
    let json = log_until_listening(&[("GONIOD_LOG__FORMAT", "json")]);
    for l in &json {
        let v: Value = serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}"));
        assert!(v["level"].is_string(), "{l}");
    }
    // The older key still works, and says it is deprecated.
    let old = log_until_listening(&[("GONIOD_LOG_FORMAT", "json")]);
    assert!(
        old.iter().all(|l| serde_json::from_str::<Value>(l).is_ok()),
        "{old:?}"
    );
    assert!(old.iter().any(|l| l.contains("deprecated")), "{old:?}");
}
