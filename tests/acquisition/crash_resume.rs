//! Crash test: `kill -9` the goniod process mid-scan, start it again, and the scan resumes by
//! itself from its last checkpoint and completes. The final sample set equals that of an
//! uninterrupted run with the same simulator seed, by count and content.

use goniod::acquisition::connect::{sim_next_to, SimProcess};
use goniod::acquisition::kinematics::InstrumentModel;
use goniod::acquisition::path;
use goniod::acquisition::plan::{PlanFormat, ScanPlan};
use goniod::store::Store;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const PLAN: &str = r#"{"incident": [{"theta": 30, "phi": 0}, {"theta": 150, "phi": 90}],
    "hemispheres": ["reflection", "transmission"], "path_spacing_deg": 10, "step_deg": 1.0,
    "peak": {"radius_deg": 1.0, "step_deg": 0.25}}"#;

fn goniod() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_goniod"))
}

fn sim(seed: &str, extra: &[&str]) -> SimProcess {
    let exe = sim_next_to(&goniod());
    assert!(
        exe.exists(),
        "gonio-sim not found at {}: run `cargo build -p gonio-sim`",
        exe.display()
    );
    let args: Vec<String> = [
        "--material",
        "frosted-glass",
        "--seed",
        seed,
        "--speed",
        "40",
    ]
    .iter()
    .chain(extra)
    .map(|s| s.to_string())
    .collect();
    SimProcess::spawn(&exe, &args).unwrap()
}

fn run_to_end(args: &[&str], limit: Duration) {
    let mut child = Command::new(goniod())
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t = Instant::now();
    loop {
        if let Some(st) = child.try_wait().unwrap() {
            assert!(st.success(), "goniod {args:?} failed: {st}");
            return;
        }
        if t.elapsed() > limit {
            let _ = child.kill();
            panic!("goniod {args:?} did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// (segment, seq, theta, phi, raw, range, bsdf, flags) as bits: everything but the time stamp.
type Key = (u32, u32, u64, u64, u64, u8, u64, u8);

async fn samples(db: &Path) -> (String, Vec<Key>, Vec<Option<i64>>) {
    let store = Store::open(db).await.unwrap();
    let scan = store.scans().await.unwrap().remove(0);
    let segs = store.segments(scan.id, None).await.unwrap();
    let runs = segs.iter().map(|s| s.run_id).collect();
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
    (scan.state, keys, runs)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn crash_mid_scan_resumes_from_checkpoint_and_matches_an_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let plan = dir.path().join("plan.json");
    std::fs::write(&plan, PLAN).unwrap();
    let plan = plan.to_str().unwrap().to_string();
    let limit = Duration::from_secs(90);

    // The uninterrupted reference run.
    let reference = dir.path().join("reference.db");
    {
        let s = sim("11", &[]);
        run_to_end(
            &[
                "scan",
                "run",
                &plan,
                "--material",
                "m",
                "--database",
                reference.to_str().unwrap(),
                "--device",
                &s.pty,
            ],
            limit,
        );
    }

    // The same plan, killed with SIGKILL once a few segments are committed. The simulator's
    // line goes dead after the samples of the first ten segments, so the run cannot finish
    // before the kill however slowly this test polls.
    let crashed = dir.path().join("crashed.db");
    let before_kill;
    {
        let p = ScanPlan::parse(PLAN, PlanFormat::Json, "plan").unwrap();
        let layout = path::layout(&p, &InstrumentModel::simulator());
        let ten: u32 = layout[0].coarse.iter().take(10).map(|s| s.points).sum();
        let outage = format!("{ten},1000000");
        let s = sim("11", &["--fault-link-outage", &outage]);
        let mut child = Command::new(goniod())
            .args([
                "scan",
                "run",
                &plan,
                "--material",
                "m",
                "--database",
                crashed.to_str().unwrap(),
                "--device",
                &s.pty,
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let t = Instant::now();
        loop {
            assert!(t.elapsed() < limit, "no checkpoints appeared");
            assert!(
                child.try_wait().unwrap().is_none(),
                "finished before the kill"
            );
            if crashed.exists() {
                let store = Store::open(&crashed).await.unwrap();
                let scans = store.scans().await.unwrap();
                let n = match scans.first() {
                    Some(sc) => store.committed_segments(sc.id).await.unwrap().len(),
                    None => 0,
                };
                store.close().await;
                if n >= 6 {
                    break;
                }
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        child.kill().unwrap(); // SIGKILL
        let _ = child.wait();
        let store = Store::open(&crashed).await.unwrap();
        let sc = store.scans().await.unwrap().remove(0);
        // Running, or suspended if the dead line was noticed before the kill: either way a
        // state the next start resumes from.
        assert!(
            sc.state == "running" || sc.state == "suspended",
            "the dead process left the scan {}",
            sc.state
        );
        before_kill = store.committed_segments(sc.id).await.unwrap();
        assert!(before_kill.len() >= 6);
        assert!(sc.done_samples < sc.total_samples);
        store.close().await;
    }

    // Restart on a fresh simulator with the same seed: no operator action beyond starting it.
    {
        let s = sim("11", &[]);
        run_to_end(
            &[
                "scan",
                "resume",
                "--database",
                crashed.to_str().unwrap(),
                "--device",
                &s.pty,
            ],
            limit,
        );
    }

    let (ref_state, ref_keys, _) = samples(&reference).await;
    let (state, keys, runs) = samples(&crashed).await;
    assert_eq!(ref_state, "done");
    assert_eq!(state, "done");
    assert_eq!(keys.len(), ref_keys.len(), "sample count");
    let mut unique = keys.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), keys.len(), "duplicated samples");
    assert!(
        keys == ref_keys,
        "sample content differs from the uninterrupted run"
    );

    // The checkpointed segments were kept from the first run, the rest came from the second.
    let store = Store::open(&crashed).await.unwrap();
    let sc = store.scans().await.unwrap().remove(0);
    let r = store.runs(sc.id).await.unwrap();
    assert_eq!(r.len(), 2);
    assert_eq!(r[1].1, "resume after restart");
    let first_run = r[0].0;
    for (i, run) in runs.iter().enumerate() {
        let kept = before_kill.contains(&(i as u32));
        assert_eq!(*run == Some(first_run), kept, "segment {i}");
    }
    let ints = store.interruptions(sc.id).await.unwrap();
    assert!(ints.iter().any(|i| i.kind == "restart"));
    assert_eq!(sc.done_samples, sc.total_samples);
}
