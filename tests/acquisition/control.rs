//! Run control on `gonio-sim` over a pty: pause and resume at segment boundaries, abort that
//! keeps the data and the reason, continuing an aborted scan as a new run, the FIFO queue, and
//! each suspender tripping under the simulator's fault injection.

use goniod::acquisition::connect::{connect_serial, sim_next_to, SimProcess};
use goniod::acquisition::engine::{
    continue_scan, submit, Engine, EngineConfig, EngineHandle, Mode, RunCommand, Submission,
};
use goniod::acquisition::kinematics::InstrumentModel;
use goniod::acquisition::plan::{PlanFormat, ScanPlan};
use goniod::acquisition::state::RunState;
use goniod::device::Goniometer;
use goniod::store::{ScanRecord, Store};
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

const PLAN: &str = r#"{"incident": [{"theta": 30, "phi": 0}],
    "hemispheres": ["reflection", "transmission"], "path_spacing_deg": 10, "step_deg": 1.0}"#;
const SMALL: &str = r#"{"incident": [{"theta": 10, "phi": 0}], "hemispheres": ["reflection"],
    "path_spacing_deg": 20, "step_deg": 2.0}"#;

struct Bench {
    store: Store,
    model: InstrumentModel,
    dev: Arc<dyn Goniometer>,
    _sim: SimProcess,
    _dir: tempfile::TempDir,
}

async fn bench(extra: &[&str]) -> Bench {
    let exe = sim_next_to(Path::new(env!("CARGO_BIN_EXE_goniod")));
    assert!(
        exe.exists(),
        "gonio-sim not found at {}: run `cargo build -p gonio-sim`",
        exe.display()
    );
    let mut args: Vec<String> = [
        "--material",
        "frosted-glass",
        "--seed",
        "3",
        "--speed",
        "40",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.extend(extra.iter().map(|s| s.to_string()));
    let sim = SimProcess::spawn(&exe, &args).unwrap();
    let dev: Arc<dyn Goniometer> = Arc::new(connect_serial(&sim.pty, 115200).await.unwrap());
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path().join("control.db")).await.unwrap();
    let model = InstrumentModel::of_device(dev.as_ref());
    Bench {
        store,
        model,
        dev,
        _sim: sim,
        _dir: dir,
    }
}

impl Bench {
    async fn submit(&self, plan: &str) -> i64 {
        let plan = ScanPlan::parse(plan, PlanFormat::Json, "test").unwrap();
        submit(
            &self.store,
            &plan,
            &self.model,
            &Submission {
                material: "glass".into(),
                ..Default::default()
            },
        )
        .await
        .unwrap()
    }

    fn engine(&self) -> EngineHandle {
        let cfg = EngineConfig {
            suspend_poll: Duration::from_millis(100),
            event_timeout: Duration::from_secs(5),
            ..EngineConfig::default()
        };
        Engine::new(self.store.clone(), self.dev.clone(), cfg).spawn(Mode::Forever)
    }

    /// Waits (bounded) until `pred` holds for the scan.
    async fn wait(&self, scan: i64, what: &str, pred: impl Fn(&ScanRecord) -> bool) -> ScanRecord {
        let t = Instant::now();
        loop {
            let r = self.store.scan(scan).await.unwrap();
            if pred(&r) {
                return r;
            }
            assert!(
                t.elapsed() < Duration::from_secs(60),
                "scan {scan}: timed out waiting for {what}; now {} ({:?}) {}/{}",
                r.state,
                r.state_reason,
                r.done_samples,
                r.total_samples
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pause_resume_abort_continue_and_fifo_queue() {
    let b = bench(&[]).await;
    let a = b.submit(PLAN).await;
    let second = b.submit(SMALL).await;
    let h = b.engine();

    b.wait(a, "first samples", |r| r.done_samples > 0).await;
    // Progress is in samples against a total known from the start.
    let total = b.store.scan(a).await.unwrap().total_samples;
    let p = h.progress().borrow().clone().expect("progress published");
    assert_eq!((p.scan, p.total), (a, total));
    assert!(p.done > 0 && p.done <= p.total && p.eta_s.is_finite() && p.eta_s >= 0.0);
    h.send(RunCommand::Pause(a)).await.unwrap();
    let paused = b.wait(a, "paused", |r| r.state == "paused").await;
    // Paused at a segment boundary: the counter equals the committed samples and stays put.
    assert_eq!(paused.done_samples, b.store.sample_count(a).await.unwrap());
    tokio::time::sleep(Duration::from_millis(400)).await;
    assert_eq!(
        b.store.scan(a).await.unwrap().done_samples,
        paused.done_samples
    );
    // One device, one running scan: the second one waits in the queue.
    assert_eq!(b.store.scan(second).await.unwrap().state, "queued");

    h.send(RunCommand::Resume(a)).await.unwrap();
    b.wait(a, "progress after resume", |r| {
        r.state == "running" && r.done_samples > paused.done_samples
    })
    .await;
    h.send(RunCommand::Abort {
        scan: a,
        reason: "operator: lamp change".into(),
    })
    .await
    .unwrap();
    let aborted = b.wait(a, "aborted", |r| r.state == "aborted").await;
    assert_eq!(
        aborted.state_reason.as_deref(),
        Some("operator: lamp change")
    );
    assert!(aborted.done_samples > 0 && aborted.done_samples < aborted.total_samples);
    assert_eq!(aborted.done_samples, b.store.sample_count(a).await.unwrap());
    let kept = b.store.committed_segments(a).await.unwrap();

    // FIFO: the queued scan runs next.
    b.wait(second, "second scan done", |r| r.state == "done")
        .await;

    // Continue the aborted scan as a new run: committed segments are kept, the rest measured.
    continue_scan(&b.store, a).await.unwrap();
    let done = b
        .wait(a, "continued scan done", |r| r.state == "done")
        .await;
    assert_eq!(done.done_samples, done.total_samples);
    assert_eq!(b.store.sample_count(a).await.unwrap(), done.total_samples);
    let segs = b.store.segments(a, None).await.unwrap();
    let runs = b.store.runs(a).await.unwrap();
    assert_eq!(runs.len(), 2);
    assert_eq!(runs[0].2.as_deref(), Some("aborted"));
    assert_eq!(
        (runs[1].1.as_str(), runs[1].2.as_deref()),
        ("continue", Some("done"))
    );
    for s in &segs {
        let first = s.run_id == Some(runs[0].0);
        assert_eq!(
            first,
            kept.contains(&s.seg_index),
            "segment {}",
            s.seg_index
        );
    }
    let ints = b.store.interruptions(a).await.unwrap();
    assert!(ints
        .iter()
        .any(|i| i.kind == "pause" && i.ended_at.is_some()));
    assert!(ints.iter().any(|i| i.kind == "aborted"));
    // A finished scan cannot be continued.
    assert!(continue_scan(&b.store, a).await.is_err());
    h.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn saturation_suspends_and_recovers() {
    let b = bench(&["--fault-overrange", "0.0005"]).await;
    let a = b.submit(PLAN).await;
    let h = b.engine();
    let r = b.wait(a, "done", |r| r.state == "done").await;
    assert_eq!(r.done_samples, r.total_samples);
    let ints = b.store.interruptions(a).await.unwrap();
    let sat: Vec<_> = ints.iter().filter(|i| i.kind == "saturation").collect();
    assert!(!sat.is_empty(), "{ints:?}");
    assert!(sat.iter().all(|i| i.ended_at.is_some()));
    h.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lost_communication_suspends_and_recovers_after_a_device_reset() {
    let b = bench(&["--fault-reset-after", "1500"]).await;
    let a = b.submit(PLAN).await;
    let h = b.engine();
    let r = b.wait(a, "done", |r| r.state == "done").await;
    assert_eq!(r.done_samples, r.total_samples);
    // Every segment complete: the one cut by the reset was measured again from its start.
    for s in b.store.segments(a, None).await.unwrap() {
        assert_eq!(s.samples.len() as u32, s.points);
        assert!(s.samples.iter().enumerate().all(|(k, x)| x.seq == k as u32));
    }
    let ints = b.store.interruptions(a).await.unwrap();
    assert!(ints.iter().any(|i| i.kind == "device_reset"), "{ints:?}");
    let comms: Vec<_> = ints.iter().filter(|i| i.kind == "comms").collect();
    assert!(!comms.is_empty() && comms.iter().all(|i| i.ended_at.is_some()));
    h.shutdown().await.unwrap();
}

/// Seconds since the epoch day start of a store timestamp (`YYYY-MM-DDTHH:MM:SS.sssZ`), for
/// differences within a test.
fn stamp_s(t: &str) -> f64 {
    let day: f64 = t[8..10].parse().unwrap();
    let h: f64 = t[11..13].parse().unwrap();
    let m: f64 = t[14..16].parse().unwrap();
    let s: f64 = t[17..t.len() - 1].parse().unwrap();
    ((day * 24.0 + h) * 60.0 + m) * 60.0 + s
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lost_link_suspends_and_recovers_when_it_comes_back() {
    // After 1500 sweep samples the line is dead both ways for 320 device seconds (8 s at
    // speed 40): longer than the driver's own retries, so the sweep fails and the
    // communication suspender takes over until the device answers again.
    let b = bench(&["--fault-link-outage", "1500,320"]).await;
    let a = b.submit(PLAN).await;
    let h = b.engine();
    let r = b.wait(a, "suspended", |r| r.state == "suspended").await;
    let at_trip = r.done_samples;
    let r = b.wait(a, "done", |r| r.state == "done").await;
    assert!(at_trip < r.total_samples);
    assert_eq!(r.done_samples, r.total_samples);
    assert_eq!(b.store.sample_count(a).await.unwrap(), r.total_samples);
    for s in b.store.segments(a, None).await.unwrap() {
        assert_eq!(s.samples.len() as u32, s.points);
        assert!(s.samples.iter().enumerate().all(|(k, x)| x.seq == k as u32));
    }
    let ints = b.store.interruptions(a).await.unwrap();
    let comms: Vec<_> = ints.iter().filter(|i| i.kind == "comms").collect();
    assert!(!comms.is_empty(), "{ints:?}");
    let first = comms[0];
    let last = comms[comms.len() - 1];
    let out_s = stamp_s(last.ended_at.as_deref().expect("ended")) - stamp_s(&first.started_at);
    eprintln!(
        "comms suspension(s): {} interruption(s), {out_s:.2} s wall from first trip to \
         recovery; messages {:?}",
        comms.len(),
        comms.iter().map(|i| i.message.as_str()).collect::<Vec<_>>()
    );
    assert!(comms.iter().all(|i| i.ended_at.is_some()));
    h.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lamp_excursion_suspends_and_the_scan_resumes_by_itself() {
    // After 1500 sweep samples the lamp ramps up 5 % over 2 device seconds, holds for 60 and
    // ramps back: out of the 2 % tolerance for ~62 device seconds (~1.6 s at speed 40).
    let b = bench(&["--fault-lamp-excursion", "1500,2,60,0.05"]).await;
    let a = b.submit(PLAN).await;
    let h = b.engine();
    let r = b.wait(a, "suspended", |r| r.state == "suspended").await;
    let reason = r.state_reason.clone().unwrap_or_default();
    assert!(reason.contains("lamp monitor"), "{r:?}");
    let at_trip = r.done_samples;
    // Nothing is resumed by hand: the engine probes the lamp and carries on when it is back.
    let r = b.wait(a, "done", |r| r.state == "done").await;
    assert_eq!(r.done_samples, r.total_samples);
    assert!(at_trip < r.total_samples);
    assert_eq!(b.store.sample_count(a).await.unwrap(), r.total_samples);
    // Every segment complete, and none committed while the lamp was out of tolerance: each
    // segment's closing monitor reading is within 2 % of the scan's reference.
    let rec = b.store.scan(a).await.unwrap();
    let cal: serde_json::Value =
        serde_json::from_str(rec.calibration_json.as_deref().unwrap()).unwrap();
    let lamp_ref = cal["lamp_ref_a"].as_f64().unwrap();
    let segs = b.store.segments(a, None).await.unwrap();
    for s in &segs {
        assert_eq!(s.samples.len() as u32, s.points);
        assert!(s.samples.iter().enumerate().all(|(k, x)| x.seq == k as u32));
        let lamp = s.lamp_monitor.unwrap();
        assert!(
            (lamp / lamp_ref - 1.0).abs() <= 0.02,
            "segment {} committed with the lamp at {lamp} (ref {lamp_ref})",
            s.seg_index
        );
    }
    // The interruption is recorded with its cause and its start and end.
    let ints = b.store.interruptions(a).await.unwrap();
    let drift: Vec<_> = ints.iter().filter(|i| i.kind == "lamp_drift").collect();
    assert_eq!(drift.len(), 1, "{ints:?}");
    let i = drift[0];
    assert!(i.message.contains("lamp monitor"), "{i:?}");
    let ended = i.ended_at.as_deref().expect("interruption ended");
    let out_s = stamp_s(ended) - stamp_s(&i.started_at);
    eprintln!(
        "lamp_drift suspension: {out_s:.2} s wall ({:.0} device s at speed 40), segment {:?}",
        out_s * 40.0,
        i.seg_index
    );
    assert!(out_s > 0.5, "{i:?}");
    h.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lamp_drift_suspends_the_scan() {
    // 300 %/h of device time: past the 2 % tolerance within a few device minutes.
    let b = bench(&["--fault-lamp-drift", "3.0"]).await;
    let a = b.submit(PLAN).await;
    let h = b.engine();
    let r = b.wait(a, "suspended", |r| r.state == "suspended").await;
    assert!(
        r.state_reason
            .as_deref()
            .unwrap_or("")
            .contains("lamp monitor"),
        "{r:?}"
    );
    // Nothing is committed while suspended.
    let n = r.done_samples;
    tokio::time::sleep(Duration::from_millis(400)).await;
    assert_eq!(b.store.scan(a).await.unwrap().done_samples, n);
    let ints = b.store.interruptions(a).await.unwrap();
    assert!(ints
        .iter()
        .any(|i| i.kind == "lamp_drift" && i.ended_at.is_none()));
    // This drift never reverses (see the excursion test for recovery): the way out is an abort.
    h.send(RunCommand::Abort {
        scan: a,
        reason: "lamp replaced".into(),
    })
    .await
    .unwrap();
    let r = b.wait(a, "aborted", |r| r.state == "aborted").await;
    assert_eq!(r.state_reason.as_deref(), Some("lamp replaced"));
    h.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forced_abort_reaches_a_running_engine_and_frees_a_stuck_scan() {
    let b = bench(&[]).await;
    let a = b.submit(PLAN).await;
    let h = b.engine();
    b.wait(a, "first samples", |r| r.done_samples > 0).await;
    // As `goniod scan abort` does from another process: through the database only.
    goniod::acquisition::engine::force_stop(&b.store, a, "forced by operator")
        .await
        .unwrap();
    let r = b.wait(a, "aborted", |r| r.state == "aborted").await;
    assert_eq!(r.state_reason.as_deref(), Some("forced by operator"));
    // The engine noticed at its next checkpoint and ended the run as aborted (its last
    // progress says so); after that nothing more is stored.
    let mut progress = h.progress();
    tokio::time::timeout(
        Duration::from_secs(60),
        progress.wait_for(|p| {
            p.as_ref()
                .is_some_and(|p| p.scan == a && p.state == RunState::Aborted)
        }),
    )
    .await
    .expect("the engine did not end the forced-out run")
    .unwrap();
    let n = b.store.sample_count(a).await.unwrap();
    h.shutdown().await.unwrap();
    assert_eq!(b.store.sample_count(a).await.unwrap(), n);
    assert!(n < r.total_samples);

    // A scan stuck in `stopping` with no engine at all is freed too.
    let stuck = b.submit(SMALL).await;
    b.store
        .set_scan_state(stuck, "stopping", None)
        .await
        .unwrap();
    let to = goniod::acquisition::engine::force_stop(&b.store, stuck, "stuck")
        .await
        .unwrap();
    assert_eq!(to.as_str(), "aborted");
    assert!(
        goniod::acquisition::engine::force_stop(&b.store, stuck, "again")
            .await
            .is_err()
    );
}
