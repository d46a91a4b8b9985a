//! The operator's daemon under the things that happen in a lab: SIGTERM with console tabs
//! open, a second process that wants to measure, a restart that must not move anything until
//! someone asks, an instrument that is missing at start-up, and a disk that fills mid-scan.
//! Every test runs a real `goniod serve` on loopback and a real simulator, on SQLite and on
//! PostgreSQL (`on_both_databases!`), except the two about the SQLite file itself: its single
//! owner, and a full disk under it.

use crate::common;

use common::{Daemon, TestDb};
use futures::StreamExt;
use goniod::acquisition::connect::{sim_next_to, SimProcess};
use goniod::store::Store;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

fn goniod() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_goniod"))
}

/// Two incidences, reflection and transmission, coarse paths and a peak patch: a few dozen
/// segments, so a scan is still running when the test acts on it.
fn plan() -> Value {
    json!({
        "incident": [{"theta": 30, "phi": 0}, {"theta": 150, "phi": 90}],
        "hemispheres": ["reflection", "transmission"],
        "path_spacing_deg": 10.0,
        "step_deg": 1.0,
        "peak": {"radius_deg": 1.0, "step_deg": 0.25}
    })
}

async fn get(c: &reqwest::Client, url: &str) -> Value {
    c.get(url).send().await.unwrap().json().await.unwrap()
}

async fn post(c: &reqwest::Client, url: &str, body: Value) -> (u16, Value) {
    let r = c
        .post(url)
        .header("content-type", "application/json")
        .body(body.to_string())
        .send()
        .await
        .unwrap();
    let status = r.status().as_u16();
    (status, r.json().await.unwrap_or(Value::Null))
}

/// Polls `GET url` until `pred` holds (a hang bound, not a timing assertion).
async fn wait_for(
    c: &reqwest::Client,
    url: &str,
    what: &str,
    pred: impl Fn(&Value) -> bool,
) -> Value {
    let start = Instant::now();
    loop {
        let v = get(c, url).await;
        if pred(&v) {
            return v;
        }
        assert!(
            start.elapsed() < Duration::from_secs(240),
            "{what}: still not the case after 240 s: {v}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn sigterm(child: &std::process::Child) {
    // SAFETY: kill(2) on our own child's pid has no memory-safety preconditions.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
}

/// (segment, seq, theta, phi, raw, range, bsdf, flags) as bits: all but the time stamp.
type Key = (u32, u32, u64, u64, u64, u8, u64, u8);

async fn sample_keys(db: impl AsRef<Path>, scan: i64) -> Vec<Key> {
    let store = Store::open(db).await.unwrap();
    let segs = store.segments(scan, None).await.unwrap();
    let keys = segs
        .iter()
        .flat_map(|s| {
            s.samples.iter().map(move |x| {
                (
                    s.seg_index,
                    x.seq,
                    x.outgoing.theta.to_bits(),
                    x.outgoing.phi.to_bits(),
                    x.raw.to_bits(),
                    x.range,
                    x.bsdf.to_bits(),
                    x.flags,
                )
            })
        })
        .collect();
    store.close().await;
    keys
}

fn sim_env(speed: &str) -> Vec<(&'static str, String)> {
    vec![
        ("GONIOD_DEVICE__SPEED", speed.to_string()),
        ("GONIOD_DEVICE__SEED", "11".to_string()),
    ]
}

fn start(dir: tempfile::TempDir, env: &[(&'static str, String)]) -> Daemon {
    start_on(dir, &TestDb::Sqlite, env)
}

fn start_on(dir: tempfile::TempDir, db: &TestDb, env: &[(&'static str, String)]) -> Daemon {
    let env: Vec<(&str, &str)> = env.iter().map(|(k, v)| (*k, v.as_str())).collect();
    Daemon::start_in_on(dir, db, &env)
}

on_both_databases!(
    sigterm_with_event_clients_pauses_the_scan_and_resume_finishes_it_unchanged,
    after_a_crash_nothing_moves_until_the_operator_resumes,
    a_device_missing_at_start_up_is_retried_and_a_queued_scan_then_runs,
);

fn sigterm_with_event_clients_pauses_the_scan_and_resume_finishes_it_unchanged(db: TestDb) {
    let runtime = rt();
    // The uninterrupted reference, on its own database.
    let reference = start(common::tempdir(), &sim_env("1000"));
    let ref_db = reference.dir.path().join("data/goniod.db");
    runtime.block_on(async {
        let c = reqwest::Client::new();
        let (st, v) = post(
            &c,
            &reference.url("/api/scans"),
            json!({"material": "m", "plan": plan()}),
        )
        .await;
        assert_eq!(st, 201, "{v}");
        wait_for(&c, &reference.url("/api/scans/1"), "reference done", |s| {
            s["state"] == "done"
        })
        .await;
    });

    let d = start_on(common::tempdir(), &db, &sim_env("40"));
    let db = d.database();
    let mut d = d;
    let clients = runtime.block_on(async {
        let c = reqwest::Client::new();
        // Three console tabs.
        let mut clients = Vec::new();
        for _ in 0..3 {
            let r = c.get(d.url("/api/events")).send().await.unwrap();
            assert_eq!(r.status().as_u16(), 200);
            clients.push(tokio::spawn(async move {
                let mut s = r.bytes_stream();
                while let Some(Ok(_)) = s.next().await {}
            }));
        }
        let (st, v) = post(
            &c,
            &d.url("/api/scans"),
            json!({"material": "m", "plan": plan()}),
        )
        .await;
        assert_eq!(st, 201, "{v}");
        wait_for(&c, &d.url("/api/scans/1"), "some samples stored", |s| {
            s["progress"]["done"].as_u64().unwrap_or(0) > 0
        })
        .await;
        clients
    });
    sigterm(&d.child);
    // The bound is `[api] shutdown_s` (10 s); waiting up to 60 s only guards against a hang.
    let t = Instant::now();
    let status = loop {
        if let Some(st) = d.child.try_wait().unwrap() {
            break st;
        }
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the daemon did not exit after SIGTERM with event streams open"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "{status}");
    runtime.block_on(async {
        for c in clients {
            tokio::time::timeout(Duration::from_secs(30), c)
                .await
                .expect("an event stream stayed open after shutdown")
                .unwrap();
        }
        let store = Store::open(&db).await.unwrap();
        let s = store.scan(1).await.unwrap();
        assert_eq!(s.state, "paused", "{:?}", s.state_reason);
        assert!(
            s.state_reason
                .as_deref()
                .is_some_and(|r| r.starts_with("awaiting operator")),
            "{:?}",
            s.state_reason
        );
        assert!(s.done_samples < s.total_samples);
        assert_eq!(store.sample_count(1).await.unwrap(), s.done_samples);
        store.close().await;
    });

    // Restart, resume, finish: the same samples as the uninterrupted run.
    let test_db = d.db.clone();
    let dir = d.kill9();
    let d = start_on(dir, &test_db, &sim_env("1000"));
    runtime.block_on(async {
        let c = reqwest::Client::new();
        let s = get(&c, &d.url("/api/scans/1")).await;
        assert_eq!(s["state"], "paused", "{s}");
        let (st, v) = post(&c, &d.url("/api/scans/1/resume"), json!({})).await;
        assert_eq!(st, 200, "{v}");
        let s = wait_for(&c, &d.url("/api/scans/1"), "resumed scan done", |s| {
            s["state"] == "done"
        })
        .await;
        assert_eq!(s["progress"]["done"], s["progress"]["total"], "{s}");
        let ints: Vec<Value> = get(&c, &d.url("/api/scans/1/interruptions"))
            .await
            .as_array()
            .cloned()
            .unwrap_or_default();
        assert!(!ints.is_empty());
        for i in &ints {
            assert!(
                !i["ended_at"].is_null(),
                "an interruption of a finished scan is still open: {i}"
            );
        }
    });
    // The processes end; their directories (the SQLite files) stay until the comparison is made.
    let _dir = d.kill9();
    let _ref_dir = reference.kill9();
    runtime.block_on(async {
        let want = sample_keys(&ref_db, 1).await;
        let got = sample_keys(&db, 1).await;
        assert!(!want.is_empty(), "the reference scan has no samples");
        assert_eq!(got.len(), want.len(), "sample count");
        assert!(
            got == want,
            "the resumed scan's samples differ from the uninterrupted run's"
        );
    });
}

/// SQLite only: one owner per database file (on PostgreSQL, one daemon per instrument, which
/// `postgres::two_instruments_...` tests).
#[test]
fn a_second_process_never_measures_into_the_daemons_database() {
    let runtime = rt();
    let d = start(common::tempdir(), &sim_env("40"));
    let dir = d.dir.path().to_path_buf();
    std::fs::write(dir.join("plan.json"), plan().to_string()).unwrap();
    std::fs::write(
        dir.join("small.json"),
        json!({"incident": [{"theta": 20, "phi": 0}], "hemispheres": ["reflection"],
               "path_spacing_deg": 20.0, "step_deg": 2.0})
        .to_string(),
    )
    .unwrap();
    runtime.block_on(async {
        let c = reqwest::Client::new();
        let (st, v) = post(
            &c,
            &d.url("/api/scans"),
            json!({"material": "m", "plan": plan()}),
        )
        .await;
        assert_eq!(st, 201, "{v}");
        wait_for(&c, &d.url("/api/scans/1"), "scan 1 running", |s| {
            s["progress"]["done"].as_u64().unwrap_or(0) > 0
        })
        .await;
    });
    // Naming the database explicitly: refused, with the owner named.
    let out = Command::new(goniod())
        .current_dir(&dir)
        .args(["scan", "run", "small.json", "--sim", "--material", "x"])
        .args(["--database", "data/goniod.db"])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a second owner was allowed: {err}");
    assert!(err.contains("in use by goniod daemon pid"), "{err}");
    assert!(
        err.contains(&d.base),
        "the refusal does not name the daemon's address: {err}"
    );
    // Without --database: handed to the daemon, followed there, and it ends done.
    let out = Command::new(goniod())
        .current_dir(&dir)
        .args(["scan", "run", "small.json", "--material", "x"])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{text}");
    assert!(text.contains("handing the plan to it"), "{text}");
    assert!(text.contains("scan 2 done"), "{text}");
    runtime.block_on(async {
        let c = reqwest::Client::new();
        let s = wait_for(&c, &d.url("/api/scans/1"), "scan 1 done", |s| {
            s["state"] == "done"
        })
        .await;
        assert_eq!(s["progress"]["done"], s["progress"]["total"], "{s}");
        let store = Store::open(dir.join("data/goniod.db")).await.unwrap();
        let rec = store.scan(1).await.unwrap();
        assert_eq!(store.sample_count(1).await.unwrap(), rec.total_samples);
        store.close().await;
    });
}

/// A `gonio-sim` serving TCP on `addr`, logging the verbs it receives to `log`; killed when
/// dropped.
struct TcpSim {
    _sim: SimProcess,
}

impl TcpSim {
    fn start(addr: &str, log: &Path) -> TcpSim {
        let log = log.to_string_lossy();
        let args = [
            "--material",
            "frosted-glass",
            "--seed",
            "11",
            "--speed",
            "1000",
            "--tcp",
            addr,
            "--log-commands",
            log.as_ref(),
        ];
        TcpSim {
            _sim: SimProcess::spawn_tcp(&sim_next_to(&goniod()), &args).unwrap(),
        }
    }
}

fn free_port() -> String {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().to_string()
}

const MOTION: [&str; 3] = ["HOME", "MOVE", "SWEEP"];

fn motion_lines(log: &Path) -> Vec<String> {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .filter(|l| MOTION.contains(&l.trim()))
        .map(String::from)
        .collect()
}

fn after_a_crash_nothing_moves_until_the_operator_resumes(db: TestDb) {
    let runtime = rt();
    let addr = free_port();
    let log = common::tempdir();
    let log = log.path().join("commands.log");
    let _sim = TcpSim::start(&addr, &log);
    let env = vec![
        ("GONIOD_DEVICE__KIND", "tcp".to_string()),
        ("GONIOD_DEVICE__ADDRESS", addr.clone()),
    ];
    let d = start_on(common::tempdir(), &db, &env);
    runtime.block_on(async {
        let c = reqwest::Client::new();
        let (st, v) = post(
            &c,
            &d.url("/api/scans"),
            json!({"material": "m", "plan": plan()}),
        )
        .await;
        assert_eq!(st, 201, "{v}");
        wait_for(&c, &d.url("/api/scans/1"), "samples stored", |s| {
            s["progress"]["done"].as_u64().unwrap_or(0) > 0
        })
        .await;
    });
    let dir = d.kill9();
    std::fs::write(&log, "").unwrap();
    let d = start_on(dir, &db, &env);
    runtime.block_on(async {
        let c = reqwest::Client::new();
        let s = wait_for(&c, &d.url("/api/scans/1"), "awaiting operator", |s| {
            s["state"] == "paused"
        })
        .await;
        assert!(
            s["state_reason"]
                .as_str()
                .unwrap_or("")
                .starts_with("awaiting operator"),
            "{s}"
        );
        wait_for(&c, &d.url("/api/device"), "device connected", |v| {
            v["connected"] == true
        })
        .await;
        // Every request of the restarted daemon so far went through; none moved anything.
        assert_eq!(motion_lines(&log), Vec::<String>::new());
        let (st, v) = post(&c, &d.url("/api/scans/1/resume"), json!({})).await;
        assert_eq!(st, 200, "{v}");
        wait_for(&c, &d.url("/api/scans/1"), "done after resume", |s| {
            s["state"] == "done"
        })
        .await;
        assert!(
            !motion_lines(&log).is_empty(),
            "the command log saw no motion at all"
        );
        let dev = get(&c, &d.url("/api/device")).await;
        assert_eq!(
            dev["shutter_open"], false,
            "the shutter stayed open after the scan: {dev}"
        );
    });
}

fn a_device_missing_at_start_up_is_retried_and_a_queued_scan_then_runs(db: TestDb) {
    let runtime = rt();
    let addr = free_port();
    let env = vec![
        ("GONIOD_DEVICE__KIND", "tcp".to_string()),
        ("GONIOD_DEVICE__ADDRESS", addr.clone()),
    ];
    let d = start_on(common::tempdir(), &db, &env);
    let log = d.dir.path().join("commands.log");
    runtime.block_on(async {
        let c = reqwest::Client::new();
        let dev = wait_for(&c, &d.url("/api/device"), "device unavailable", |v| {
            v["state"] == "unavailable (retrying)"
        })
        .await;
        assert_eq!(dev["connected"], false);
        assert!(
            dev["error"].as_str().is_some_and(|e| !e.is_empty()),
            "{dev}"
        );
        let h = get(&c, &d.url("/api/health")).await;
        assert_eq!(h["status"], "degraded", "{h}");
        let small = json!({"incident": [{"theta": 20, "phi": 0}], "hemispheres": ["reflection"],
            "path_spacing_deg": 20.0, "step_deg": 2.0});
        let (st, v) = post(
            &c,
            &d.url("/api/scans"),
            json!({"material": "m", "plan": small}),
        )
        .await;
        assert_eq!(st, 201, "{v}");
        // The instrument appears.
        let _sim = TcpSim::start(&addr, &log);
        wait_for(&c, &d.url("/api/device"), "device connected", |v| {
            v["connected"] == true
        })
        .await;
        wait_for(&c, &d.url("/api/scans/1"), "queued scan done", |s| {
            s["state"] == "done"
        })
        .await;
        let h = get(&c, &d.url("/api/health")).await;
        assert_eq!(h["status"], "ok", "{h}");
    });
}

/// A tmpfs of its own, unmounted when dropped; `None` where this process may not mount.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, size: &str) -> Option<Tmpfs> {
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then(|| Tmpfs(dir.to_path_buf()))
    }

    fn resize(&self, size: &str) {
        let st = Command::new("mount")
            .args(["-o", &format!("remount,size={size}")])
            .arg(&self.0)
            .status()
            .unwrap();
        assert!(st.success());
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// SQLite only: a full disk under the database file (a PostgreSQL outage is the server's
/// restart, `postgres::a_scan_outlives_a_postgres_restart_...`).
#[test]
fn a_full_disk_suspends_the_scan_and_it_finishes_by_itself_once_there_is_room() {
    let runtime = rt();
    let mnt = common::tempdir();
    let Some(fs) = Tmpfs::mount(mnt.path(), "1500k") else {
        if std::env::var("REQUIRE_TMPFS").is_ok_and(|v| v == "1") {
            panic!("REQUIRE_TMPFS=1 but a tmpfs cannot be mounted here");
        }
        eprintln!("SKIPPED a_full_disk_suspends_the_scan...: cannot mount a tmpfs (needs root)");
        return;
    };
    let db = mnt.path().join("goniod.db");
    let mut env = sim_env("200");
    env.push(("GONIOD_DATABASE", db.display().to_string()));
    // A small bound, so the scan reaches it long before its end.
    env.push(("GONIOD_ACQUISITION__OUTAGE_SEGMENTS", "3".to_string()));
    let d = start(common::tempdir(), &env);
    let big = json!({
        "incident": [{"theta": 10, "phi": 0}, {"theta": 40, "phi": 0}, {"theta": 60, "phi": 0}],
        "hemispheres": ["reflection", "transmission"],
        "path_spacing_deg": 4.0,
        "step_deg": 0.5
    });
    runtime.block_on(async {
        let c = reqwest::Client::new();
        let (st, v) = post(
            &c,
            &d.url("/api/scans"),
            json!({"material": "m", "plan": big}),
        )
        .await;
        assert_eq!(st, 201, "{v}");
        let h = wait_for(&c, &d.url("/api/health"), "health degraded", |h| {
            h["status"] == "degraded"
        })
        .await;
        assert!(h["reasons"].to_string().contains("disk full"), "{h}");
        // First the scan goes on, its segments held in memory; at the bound it is suspended.
        let s = wait_for(&c, &d.url("/api/scans/1"), "scan suspended", |s| {
            s["state"] == "suspended"
        })
        .await;
        let reason = s["state_reason"].as_str().unwrap_or("");
        assert!(reason.contains("disk full"), "{s}");
        assert!(
            reason.contains("3 segments") && reason.contains("held in memory"),
            "{s}"
        );
        let dev = get(&c, &d.url("/api/device")).await;
        assert_eq!(dev["shutter_open"], false, "{dev}");
        fs.resize("64m");
        let s = wait_for(&c, &d.url("/api/scans/1"), "scan done", |s| {
            s["state"] == "done"
        })
        .await;
        assert_eq!(s["progress"]["done"], s["progress"]["total"], "{s}");
        let h = get(&c, &d.url("/api/health")).await;
        assert_eq!(h["status"], "ok", "{h}");
        let ints = get(&c, &d.url("/api/scans/1/interruptions")).await;
        assert!(ints.to_string().contains("\"storage\""), "{ints}");
    });
    drop(d);
    runtime.block_on(async {
        let store = Store::open(&db).await.unwrap();
        let rec = store.scan(1).await.unwrap();
        let keys = sample_keys(&db, 1).await;
        let mut unique: Vec<(u32, u32)> = keys.iter().map(|k| (k.0, k.1)).collect();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), keys.len(), "duplicated samples");
        assert_eq!(keys.len() as u64, rec.total_samples, "samples lost");
        store.close().await;
    });
}
