//! goniod on a real PostgreSQL server (`GONIO_TEST_POSTGRES`, started by `.ci/postgres`):
//! daemons with their own workers off and `goniod worker` processes doing the fitting, two
//! instruments measuring into one database, leases that survive `kill -9` and `SIGSTOP`, and
//! `db copy` both ways. Without a server these tests print `SKIPPED`; with
//! `REQUIRE_POSTGRES=1` they fail instead.

use crate::common::{self, Daemon};
use reqwest::StatusCode;
use serde_json::{json, Value};
use std::io::BufRead;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// A fresh database on the test server, or `None` (SKIPPED) without one.
fn fresh_db(test: &str) -> Option<String> {
    let server = goniod::store::scratch::server_for_test(test)?;
    Some(
        rt().block_on(goniod::store::scratch::create_database(&server, test))
            .expect("create a test database"),
    )
}

/// A `goniod worker` process, killed when dropped. Its stderr lines are collected.
struct Worker {
    child: Child,
    log: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
}

impl Worker {
    fn start(db: &str, lease_s: f64) -> Worker {
        let mut child = Command::new(common::goniod_bin())
            .args(["worker", "--database", db, "--workers", "1"])
            .args(["--lease-s", &lease_s.to_string()])
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn goniod worker");
        let stdout = child.stdout.take().unwrap();
        let stderr = child.stderr.take().unwrap();
        let log = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let sink = log.clone();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stderr)
                .lines()
                .map_while(Result::ok)
            {
                sink.lock().unwrap().push(line);
            }
        });
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stdout)
                .lines()
                .map_while(Result::ok)
            {
                if line.starts_with("worker ready") {
                    let _ = tx.send(());
                }
            }
        });
        rx.recv_timeout(Duration::from_secs(60))
            .expect("goniod worker did not get ready within 60 s");
        Worker { child, log }
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid has no memory-safety preconditions.
        unsafe {
            libc::kill(self.child.id() as i32, sig);
        }
    }

    fn logged(&self, needle: &str) -> bool {
        self.log.lock().unwrap().iter().any(|l| l.contains(needle))
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.signal(libc::SIGCONT);
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn daemon(db: &str, instrument: &str, workers: &str) -> Daemon {
    Daemon::start(&[
        ("GONIOD_DATABASE", db),
        ("GONIOD_DEVICE__INSTRUMENT", instrument),
        ("GONIOD_JOBS__WORKERS", workers),
        ("GONIOD_JOBS__LEASE_S", "2"),
    ])
}

/// A small plan: two incidences, reflection, coarse paths.
fn small_plan() -> Value {
    json!({
        "incident": [{"theta": 0, "phi": 0}, {"theta": 30, "phi": 0}],
        "hemispheres": ["reflection"],
        "path_spacing_deg": 8.0,
        "step_deg": 1.0,
    })
}

async fn get(c: &reqwest::Client, url: String) -> Value {
    c.get(url).send().await.unwrap().json().await.unwrap()
}

/// Submits a scan and waits (bounded) until it is `done`.
async fn measure(c: &reqwest::Client, base: &str, material: &str) -> Value {
    let r = c
        .post(format!("{base}/api/scans"))
        .json(&json!({"material": material, "plan": small_plan(), "operator": "ci"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::CREATED);
    let id = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
    let start = Instant::now();
    loop {
        let s = get(c, format!("{base}/api/scans/{id}")).await;
        if s["state"] == "done" {
            return s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(240),
            "scan did not finish: {s}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

async fn enqueue(c: &reqwest::Client, base: &str, scan: i64, kind: &str, options: Value) -> i64 {
    let r = c
        .post(format!("{base}/api/jobs"))
        .json(&json!({"scan": scan, "kind": kind, "options": options}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::CREATED, "{:?}", r.text().await);
    r.json::<Value>().await.unwrap()["id"].as_i64().unwrap()
}

async fn wait_job(c: &reqwest::Client, base: &str, job: i64, limit: Duration) -> Value {
    let start = Instant::now();
    loop {
        let j = get(c, format!("{base}/api/jobs/{job}")).await;
        if j["state"] == "done" || j["state"] == "failed" {
            return j;
        }
        assert!(start.elapsed() < limit, "job did not finish: {j}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// Reads a daemon's SSE stream until a `job` event for `job` in state `done` arrives.
async fn wait_job_event(
    c: reqwest::Client,
    url: String,
    job: i64,
    ready: tokio::sync::oneshot::Sender<()>,
) {
    use futures::StreamExt;
    let r = c.get(url).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let _ = ready.send(());
    let mut stream = r.bytes_stream();
    let mut buf = String::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(240);
    loop {
        let chunk = tokio::time::timeout_at(deadline, stream.next())
            .await
            .unwrap_or_else(|_| panic!("no `done` event for job {job}"))
            .expect("event stream ended")
            .unwrap();
        buf.push_str(&String::from_utf8_lossy(&chunk));
        while let Some(end) = buf.find("\n\n") {
            let frame: String = buf.drain(..end + 2).collect();
            let is_job = frame
                .lines()
                .any(|l| l.trim() == "event: job" || l.trim() == "event:job");
            let data: String = frame
                .lines()
                .filter_map(|l| l.strip_prefix("data:"))
                .map(str::trim)
                .collect();
            if is_job {
                if let Ok(v) = serde_json::from_str::<Value>(&data) {
                    if v["id"] == job && v["state"] == "done" {
                        return;
                    }
                }
            }
        }
    }
}

#[test]
fn daemon_on_postgres_fits_through_two_remote_workers() {
    let Some(db) = fresh_db("pg_daemon_flow") else {
        return;
    };
    let d = daemon(&db, "lab-a", "0");
    let _w1 = Worker::start(&db, 5.0);
    let _w2 = Worker::start(&db, 5.0);
    rt().block_on(async {
        let c = reqwest::Client::new();
        let scan = measure(&c, &d.base, "paper A").await;
        assert_eq!(scan["instrument"], "lab-a", "{scan}");
        let id = scan["id"].as_i64().unwrap();
        let jobs = [
            enqueue(
                &c,
                &d.base,
                id,
                "walter",
                json!({"restarts": 1, "ttree_res": 4}),
            )
            .await,
            enqueue(&c, &d.base, id, "ward", json!({"rank": 3, "resolution": 4})).await,
            enqueue(&c, &d.base, id, "compare", json!({"quick": true})).await,
        ];
        for j in jobs {
            let v = wait_job(&c, &d.base, j, Duration::from_secs(400)).await;
            assert_eq!(v["state"], "done", "{v}");
            let m = v["model"].as_i64().unwrap();
            let r = c
                .get(format!("{}/api/models/{m}/xml", d.base))
                .send()
                .await
                .unwrap();
            if v["kind"] != "compare" {
                assert_eq!(r.status(), StatusCode::OK, "model {m}");
                assert!(r.text().await.unwrap().contains("WindowElement"));
            }
        }
        // The catalogue: every model of instrument lab-a, with its scan's provenance.
        let r = c
            .get(format!("{}/api/models?instrument=lab-a&limit=2", d.base))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::OK);
        assert_eq!(r.headers()["x-total-count"], "3");
        assert!(r.headers()["link"].to_str().unwrap().contains("offset=2"));
        let page: Value = r.json().await.unwrap();
        assert_eq!(page.as_array().unwrap().len(), 2);
        assert_eq!(page[0]["provenance"]["instruments"], json!(["lab-a"]));
        assert_eq!(page[0]["provenance"]["materials"], json!(["paper A"]));
        let none: Value = get(&c, format!("{}/api/models?instrument=lab-b", d.base)).await;
        assert_eq!(none, json!([]));
        let r = c
            .get(format!("{}/api/scans?created_after=yesterday", d.base))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::UNPROCESSABLE_ENTITY);
    });
}

#[test]
fn two_instruments_measure_into_one_database_and_see_each_others_jobs() {
    let Some(db) = fresh_db("pg_two_instruments") else {
        return;
    };
    let a = daemon(&db, "lab-a", "0");
    let b = daemon(&db, "lab-b", "0");
    // A second daemon for the same instrument is refused.
    let out = Command::new(common::goniod_bin())
        .arg("serve")
        .env("GONIOD_LISTEN", "127.0.0.1:0")
        .env("GONIOD_DATABASE", &db)
        .env("GONIOD_DEVICE__INSTRUMENT", "lab-a")
        .env("GONIOD_DEVICE__SPEED", "1000")
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("lab-a"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let _w = Worker::start(&db, 5.0);
    rt().block_on(async {
        let c = reqwest::Client::new();
        let (sa, sb) = tokio::join!(
            measure(&c, &a.base, "paper A"),
            measure(&c, &b.base, "paper B")
        );
        assert_eq!(
            (sa["instrument"].clone(), sb["instrument"].clone()),
            (json!("lab-a"), json!("lab-b"))
        );
        assert_ne!(sa["id"], sb["id"]);
        assert_eq!(sa["progress"]["done"], sa["progress"]["total"]);
        assert_eq!(sb["progress"]["done"], sb["progress"]["total"]);
        // Each daemon lists both instruments' scans, and filters them.
        let all = get(&c, format!("{}/api/scans", a.base)).await;
        assert_eq!(all.as_array().unwrap().len(), 2, "{all}");
        let only_b = get(&c, format!("{}/api/scans?instrument=lab-b", a.base)).await;
        assert_eq!(only_b.as_array().unwrap().len(), 1);
        assert_eq!(only_b[0]["material"], "paper B");

        // A job queued through one daemon and fitted by the worker shows up finished in the
        // other daemon's event stream.
        for (from, watch, scan) in [(&a, &b, &sa), (&b, &a, &sb)] {
            let (tx, rx) = tokio::sync::oneshot::channel();
            let url = format!("{}/api/events", watch.base);
            let c2 = c.clone();
            let sid = scan["id"].as_i64().unwrap();
            // The job's id is not known before it is queued: watch for the next one.
            let next: i64 = get(&c, format!("{}/api/jobs", from.base))
                .await
                .as_array()
                .map_or(0, |v| v.len() as i64)
                + 1;
            let follower = tokio::spawn(wait_job_event(c2, url, next, tx));
            rx.await.unwrap();
            let job = enqueue(&c, &from.base, sid, "walter", json!({"restarts": 1})).await;
            assert_eq!(job, next);
            follower.await.unwrap();
        }
    });
}

/// Measures one scan for the queue tests, through a daemon that then goes away.
fn one_scan(db: &str) -> i64 {
    let d = daemon(db, "lab-q", "0");
    rt().block_on(async {
        let c = reqwest::Client::new();
        measure(&c, &d.base, "paper Q").await["id"]
            .as_i64()
            .unwrap()
    })
}

async fn lease_owner(store: &goniod::store::Store, job: i64) -> Option<String> {
    sqlx::query_scalar::<_, Option<String>>("SELECT lease_owner FROM jobs WHERE id = $1")
        .bind(job)
        .fetch_one(store.pool())
        .await
        .unwrap()
}

#[test]
fn forty_jobs_over_three_workers_run_once_and_leases_survive_kill_and_pause() {
    let Some(db) = fresh_db("pg_forty_jobs") else {
        return;
    };
    let scan = one_scan(&db);
    rt().block_on(async {
        let store = goniod::store::Store::open(&db).await.unwrap();
        let q = goniod::jobs::Queue::new(store.clone());
        let opts = json!({"restarts": 1});
        let mut ids = Vec::new();
        for _ in 0..40 {
            ids.push(q.enqueue("walter", &[scan], &opts, 3).await.unwrap());
        }
        {
            // Long leases: on a loaded machine a late heartbeat must not hand a job over here.
            let _w: Vec<Worker> = (0..3).map(|_| Worker::start(&db, 60.0)).collect();
            let start = Instant::now();
            loop {
                let done = q
                    .list()
                    .await
                    .unwrap()
                    .iter()
                    .filter(|j| j.state == "done")
                    .count();
                if done == 40 {
                    break;
                }
                assert!(
                    start.elapsed() < Duration::from_secs(600),
                    "{done} of 40 done"
                );
                tokio::time::sleep(Duration::from_millis(250)).await;
            }
        }
        let jobs = q.list().await.unwrap();
        assert!(
            jobs.iter().all(|j| j.state == "done" && j.attempts == 1),
            "{jobs:?}"
        );
        let models = store.model_views().await.unwrap();
        assert_eq!(models.len(), 40, "one model per job");
        let mut job_models: Vec<i64> = jobs.iter().filter_map(|j| j.model).collect();
        job_models.sort();
        job_models.dedup();
        assert_eq!(job_models.len(), 40);

        // kill -9 mid-job: the job finishes on another worker as attempt 2, with one model.
        let slow = json!({"rank": 3, "resolution": 5});
        for (signal, name) in [(libc::SIGKILL, "kill -9"), (libc::SIGSTOP, "SIGSTOP")] {
            let before = store.model_views().await.unwrap().len();
            let job = q.enqueue("ward", &[scan], &slow, 3).await.unwrap();
            let first = Worker::start(&db, 2.0);
            let start = Instant::now();
            loop {
                if let Some(owner) = lease_owner(&store, job).await {
                    assert!(owner.contains(&format!("-{}-", first.pid())), "{owner}");
                    break;
                }
                assert!(
                    start.elapsed() < Duration::from_secs(60),
                    "{name}: never claimed"
                );
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            first.signal(signal);
            // The first worker's short lease lets the job go; the second holds it for long.
            let second = Worker::start(&db, 60.0);
            let start = Instant::now();
            let v = loop {
                let v = q.get(job).await.unwrap().unwrap();
                if v.state == "done" {
                    break v;
                }
                assert!(start.elapsed() < Duration::from_secs(300), "{name}: {v:?}");
                tokio::time::sleep(Duration::from_millis(200)).await;
            };
            assert_eq!(v.attempts, 2, "{name}: {v:?}");
            if signal == libc::SIGSTOP {
                // The paused worker wakes up, finishes its fit, and is refused.
                first.signal(libc::SIGCONT);
                let start = Instant::now();
                while !first.logged("lease was lost") {
                    assert!(
                        start.elapsed() < Duration::from_secs(300),
                        "the paused worker never reported its refused result"
                    );
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
            }
            let after = store.model_views().await.unwrap().len();
            assert_eq!(after, before + 1, "{name}: exactly one model");
            assert_eq!(q.get(job).await.unwrap().unwrap().model, v.model);
            drop(second);
            drop(first);
        }
    });
}

#[test]
fn db_copy_moves_everything_both_ways_with_identical_checksums() {
    let Some(pg) = fresh_db("pg_db_copy") else {
        return;
    };
    // A lab's SQLite database with a measured scan, a fitted model and a compare report.
    let d = Daemon::start(&[("GONIOD_JOBS__LEASE_S", "5")]);
    let sqlite = d.dir.path().join("data/goniod.db");
    rt().block_on(async {
        let c = reqwest::Client::new();
        let s = measure(&c, &d.base, "paper C").await;
        let id = s["id"].as_i64().unwrap();
        let j = enqueue(&c, &d.base, id, "walter", json!({"restarts": 1})).await;
        assert_eq!(
            wait_job(&c, &d.base, j, Duration::from_secs(300)).await["state"],
            "done"
        );
    });
    let dir = d.kill9();
    let sqlite_copy = dir.path().join("back.db");
    let run = |args: &[&str]| {
        let out = Command::new(common::goniod_bin())
            .args(args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "goniod {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).to_string()
    };
    let s = sqlite.to_string_lossy().to_string();
    let b = sqlite_copy.to_string_lossy().to_string();
    run(&["db", "copy", "--from", &s, "--to", &pg]);
    run(&["db", "copy", "--from", &pg, "--to", &b]);
    let sums: Vec<Value> = [&s, &pg, &b]
        .iter()
        .map(|db| {
            serde_json::from_str(&run(&["db", "checksum", "--database", db, "--json"])).unwrap()
        })
        .collect();
    assert_eq!(sums[0], sums[1]);
    assert_eq!(sums[1], sums[2]);
    let rows = |t: &str| {
        sums[0]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["table"] == t)
            .unwrap()["rows"]
            .as_u64()
            .unwrap()
    };
    assert!(rows("segments") > 0 && rows("models") == 1 && rows("jobs") == 1);
    // A copy into a database that holds data is refused, naming the table.
    let out = Command::new(common::goniod_bin())
        .args(["db", "copy", "--from", &s, "--to", &pg])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not empty"));
    // The copy serves: a daemon on it lists the scan and its model, and new ids follow on.
    let d = Daemon::start(&[
        ("GONIOD_DATABASE", pg.as_str()),
        ("GONIOD_JOBS__WORKERS", "1"),
    ]);
    rt().block_on(async {
        let c = reqwest::Client::new();
        let models = get(&c, format!("{}/api/models", d.base)).await;
        assert_eq!(models.as_array().unwrap().len(), 1);
        let s = measure(&c, &d.base, "paper D").await;
        assert_eq!(s["id"], 2);
    });
}

/// A PostgreSQL cluster of the test's own (the restart would cut every other test's
/// connections on the shared one), stopped when dropped.
struct OwnCluster {
    base: std::path::PathBuf,
    port: u16,
    url: String,
}

impl OwnCluster {
    fn script() -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(".ci/postgres")
    }

    fn start(port: u16) -> OwnCluster {
        let base = std::env::temp_dir().join(format!("goniod-pg-{}-{port}", std::process::id()));
        let out = Command::new(Self::script())
            .env("PGBASE", &base)
            .env("GONIOD_PG_PORT", port.to_string())
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            ".ci/postgres: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let url = String::from_utf8_lossy(&out.stdout).trim().to_string();
        OwnCluster { base, port, url }
    }

    /// `.ci/postgres stop` (an immediate stop, as a crash: every connection is cut) or `up`.
    fn run(&self, what: &str) {
        let out = Command::new(Self::script())
            .arg(what)
            .env("PGBASE", &self.base)
            .env("GONIOD_PG_PORT", self.port.to_string())
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            ".ci/postgres {what}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

impl Drop for OwnCluster {
    fn drop(&mut self) {
        let _ = Command::new(Self::script())
            .arg("stop")
            .env("PGBASE", &self.base)
            .env("GONIOD_PG_PORT", self.port.to_string())
            .output();
        let _ = std::fs::remove_dir_all(&self.base);
    }
}

/// Polls `url` (bounded: a hang guard) until `pred` holds for its JSON.
async fn wait_until(
    c: &reqwest::Client,
    url: String,
    what: &str,
    pred: impl Fn(&Value) -> bool,
) -> Value {
    let start = Instant::now();
    loop {
        if let Ok(r) = c.get(&url).send().await {
            if let Ok(v) = r.json::<Value>().await {
                if pred(&v) {
                    return v;
                }
                assert!(
                    start.elapsed() < Duration::from_secs(240),
                    "{what}: not the case after 240 s: {v}"
                );
            }
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// The server goes down mid-scan and stays down until the daemon shows that it holds measured
/// segments in memory (the scan goes on) and the worker has found it gone; then it comes back. The scan ends `done` with the
/// samples of an uninterrupted run; the daemon holds its instrument lock again (a second
/// daemon for the instrument is refused); a `goniod worker` rode out the outage with backoff,
/// said so once, and fits a job queued afterwards.
#[test]
fn a_scan_outlives_a_postgres_restart_with_nothing_lost_or_doubled() {
    // Needs PostgreSQL's programs, as every test here does: the shared server says they are.
    if goniod::store::scratch::server_for_test("pg_restart_mid_scan").is_none() {
        return;
    }
    let cluster = OwnCluster::start(54330 + (std::process::id() % 500) as u16);
    let db = rt()
        .block_on(goniod::store::scratch::create_database(
            &cluster.url,
            "restart",
        ))
        .unwrap();
    // The reference: the same plan, uninterrupted, on SQLite.
    let reference = Daemon::start(&[("GONIOD_DEVICE__SPEED", "100")]);
    let d = Daemon::start(&[
        ("GONIOD_DATABASE", db.as_str()),
        ("GONIOD_DEVICE__SPEED", "100"),
        ("GONIOD_DEVICE__INSTRUMENT", "lab-r"),
        ("GONIOD_JOBS__WORKERS", "0"),
    ]);
    let worker = Worker::start(&db, 30.0);
    rt().block_on(async {
        let c = reqwest::Client::new();
        let r = c
            .post(format!("{}/api/scans", d.base))
            .json(&json!({"material": "paper R", "plan": small_plan()}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::CREATED);
        let id = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
        // Wait for the first committed segment, then take the server down for 3 s.
        let start = Instant::now();
        loop {
            let s = get(&c, format!("{}/api/scans/{id}", d.base)).await;
            if s["progress"]["done"].as_u64().unwrap_or(0) > 0 {
                assert_ne!(s["state"], "done", "the scan ended before the restart: {s}");
                break;
            }
            assert!(start.elapsed() < Duration::from_secs(120), "{s}");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        cluster.run("stop");
        let h = wait_until(&c, format!("{}/api/health", d.base), "segments held", |h| {
            h["reasons"].to_string().contains("held in memory")
        })
        .await;
        assert_eq!(h["status"], "degraded", "{h}");
        // ... and until the worker has found the server gone.
        let start = Instant::now();
        while !worker.logged("claiming a job failed") {
            assert!(
                start.elapsed() < Duration::from_secs(120),
                "the worker never noticed the outage"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        cluster.run("up");
        let start = Instant::now();
        let done = loop {
            let r = c
                .get(format!("{}/api/scans/{id}", d.base))
                .send()
                .await
                .unwrap();
            if r.status() == StatusCode::OK {
                let s: Value = r.json().await.unwrap();
                if s["state"] == "done" {
                    break s;
                }
                assert!(
                    !matches!(s["state"].as_str(), Some("failed" | "aborted")),
                    "{s}"
                );
            }
            assert!(
                start.elapsed() < Duration::from_secs(300),
                "the scan did not finish"
            );
            tokio::time::sleep(Duration::from_millis(200)).await;
        };
        assert_eq!(
            done["progress"]["done"], done["progress"]["total"],
            "{done}"
        );
        let uninterrupted = measure(&c, &reference.base, "paper R").await;
        assert_eq!(
            done["progress"]["total"],
            uninterrupted["progress"]["total"]
        );
        let pg = goniod::store::Store::open(&db).await.unwrap();
        let sqlite = goniod::store::Store::open(reference.dir.path().join("data/goniod.db"))
            .await
            .unwrap();
        assert_eq!(
            segment_keys(&pg, id).await,
            segment_keys(&sqlite, uninterrupted["id"].as_i64().unwrap()).await,
            "the samples differ from the uninterrupted run's"
        );
        // The instrument lock was taken again after the restart.
        let out = Command::new(common::goniod_bin())
            .arg("serve")
            .env("GONIOD_LISTEN", "127.0.0.1:0")
            .env("GONIOD_DATABASE", &db)
            .env("GONIOD_DEVICE__INSTRUMENT", "lab-r")
            .env("GONIOD_DEVICE__SPEED", "1000")
            .output()
            .unwrap();
        assert!(
            !out.status.success(),
            "a second daemon for lab-r was allowed"
        );
        assert!(String::from_utf8_lossy(&out.stderr).contains("lab-r"));
        // The worker waited the outage out and works on.
        let q = goniod::jobs::Queue::new(pg.clone());
        let job = q
            .enqueue("walter", &[id], &json!({"restarts": 1}), 3)
            .await
            .unwrap();
        let start = Instant::now();
        while q.get(job).await.unwrap().unwrap().state != "done" {
            assert!(
                start.elapsed() < Duration::from_secs(300),
                "the worker fitted nothing after the outage"
            );
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        let lines = worker.log.lock().unwrap().clone();
        let failed = lines
            .iter()
            .filter(|l| l.contains("claiming a job failed"))
            .count();
        assert_eq!(failed, 1, "one warning per outage: {lines:#?}");
        assert!(
            lines
                .iter()
                .any(|l| l.contains("the database answers again")),
            "{lines:#?}"
        );
    });
}

/// (segment, seq, theta, phi, raw, bsdf bits) of a scan's samples, in order.
async fn segment_keys(
    store: &goniod::store::Store,
    scan: i64,
) -> Vec<(u32, u32, u64, u64, u64, u64)> {
    store
        .segments(scan, None)
        .await
        .unwrap()
        .iter()
        .flat_map(|s| {
            s.samples.iter().map(move |x| {
                (
                    s.seg_index,
                    x.seq,
                    x.outgoing.theta.to_bits(),
                    x.outgoing.phi.to_bits(),
                    x.raw.to_bits(),
                    x.bsdf.to_bits(),
                )
            })
        })
        .collect()
}

/// Another session takes the instrument's lock while the daemon's lock connection is cut (as
/// another daemon could after a server restart): the daemon stops measuring (the scan
/// suspended, the engine degraded, naming the cause) until the lock is free, then takes it
/// again and the scan ends `done` with every sample once.
#[test]
fn a_daemon_that_loses_its_instrument_to_another_measures_nothing_until_it_is_back() {
    let Some(db) = fresh_db("pg_lock_taken") else {
        return;
    };
    let d = Daemon::start(&[
        ("GONIOD_DATABASE", db.as_str()),
        ("GONIOD_DEVICE__SPEED", "100"),
        ("GONIOD_DEVICE__INSTRUMENT", "lab-l"),
        ("GONIOD_JOBS__WORKERS", "0"),
    ]);
    rt().block_on(async {
        use sqlx::Connection;
        let c = reqwest::Client::new();
        let r = c
            .post(format!("{}/api/scans", d.base))
            .json(&json!({"material": "paper L", "plan": small_plan()}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::CREATED);
        let id = r.json::<Value>().await.unwrap()["id"].as_i64().unwrap();
        wait_until(
            &c,
            format!("{}/api/scans/{id}", d.base),
            "first segment",
            |s| s["progress"]["done"].as_u64().unwrap_or(0) > 0,
        )
        .await;
        // Cut the daemon's lock session and queue for the lock at once: the server grants it
        // to this waiting session when the cut one ends, before the daemon can ask again.
        let mut thief = sqlx::postgres::PgConnection::connect(&db).await.unwrap();
        let cut: Vec<bool> = sqlx::query_scalar(
            "SELECT pg_terminate_backend(pid) FROM pg_locks
             WHERE locktype = 'advisory' AND granted AND pid <> pg_backend_pid()
               AND database = (SELECT oid FROM pg_database WHERE datname = current_database())",
        )
        .fetch_all(&mut thief)
        .await
        .unwrap();
        assert_eq!(cut, vec![true], "the daemon's lock session");
        sqlx::query("SELECT pg_advisory_lock(hashtextextended('goniod instrument ' || $1, 0))")
            .bind("lab-l")
            .execute(&mut thief)
            .await
            .unwrap();
        let h = wait_until(&c, format!("{}/api/health", d.base), "lock lost", |h| {
            h["reasons"]
                .to_string()
                .contains("taken by another goniod daemon")
        })
        .await;
        assert_eq!(h["status"], "degraded", "{h}");
        let s = wait_until(&c, format!("{}/api/scans/{id}", d.base), "suspended", |s| {
            s["state"] == "suspended"
        })
        .await;
        assert_ne!(s["progress"]["done"], s["progress"]["total"], "{s}");
        // The other holder goes away: the daemon takes its instrument back and finishes.
        thief.close().await.unwrap();
        let done = wait_until(&c, format!("{}/api/scans/{id}", d.base), "done", |s| {
            s["state"] == "done"
        })
        .await;
        assert_eq!(
            done["progress"]["done"], done["progress"]["total"],
            "{done}"
        );
        let store = goniod::store::Store::open(&db).await.unwrap();
        let keys = segment_keys(&store, id).await;
        let mut unique: Vec<(u32, u32)> = keys.iter().map(|k| (k.0, k.1)).collect();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), keys.len(), "duplicated samples");
        assert_eq!(
            keys.len() as u64,
            store.scan(id).await.unwrap().total_samples
        );
        let ints = wait_until(
            &c,
            format!("{}/api/scans/{id}/interruptions", d.base),
            "interruption",
            |_| true,
        )
        .await;
        assert!(ints.to_string().contains("instrument_lock"), "{ints}");
    });
}
