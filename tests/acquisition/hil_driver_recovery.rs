//! Driver recovery over a real pty with CRC off, where damaged lines are not recognised as
//! damaged: an `END` line can vanish, a short count can be a lost digit, a `SWEEP` or `RESEND`
//! reply can be lost. Every sweep must still deliver each of its samples once, in order, and
//! leave nothing behind (no pending request, no sweep the driver thinks is running).

use crate::hil_support;

use goniod::device::driver::{Driver, DriverConfig};
use goniod::device::geometry::{DetectorPos, SamplePose};
use goniod::device::goniometer::{DeviceEvent, Goniometer, SweepEvent, SweepPath, SweepSegment};
use goniod::device::transport::SerialTransport;
use hil_support::*;
use std::time::Duration;

fn path(plan: u64) -> SweepPath {
    SweepPath {
        plan,
        sample: SamplePose {
            theta: 20.0,
            phi: 0.0,
        },
        segments: [180.0, 170.0]
            .iter()
            .map(|&phi| SweepSegment {
                from: DetectorPos { theta: 10.0, phi },
                to: DetectorPos { theta: 60.0, phi },
                speed_deg_s: 150.0,
            })
            .collect(),
        rate_hz: 1000.0,
    }
}

fn expected(p: &SweepPath) -> u64 {
    p.segments
        .iter()
        .map(|s| s.sample_count(p.rate_hz) as u64)
        .sum()
}

fn lossy_config() -> DriverConfig {
    DriverConfig {
        crc: false,
        reply_timeout: Duration::from_millis(300),
        sweep_idle: Duration::from_millis(400),
        retries: 5,
        ..DriverConfig::default()
    }
}

/// Without CRC a damaged reply can parse as a wrong one: connecting is retried, as an
/// operator would; what is under test is what happens afterwards.
async fn connect_lossy(sim: &Sim, cfg: DriverConfig) -> Driver {
    for _ in 0..10 {
        let t = SerialTransport {
            path: sim.path.clone(),
            baud: 115_200,
        };
        match tokio::time::timeout(BOUND, Driver::connect(Box::new(t), cfg.clone())).await {
            Ok(Ok(d)) => match d.home().await {
                Ok(()) => return d,
                Err(e) => eprintln!("home: {e}"),
            },
            Ok(Err(e)) => eprintln!("connect: {e}"),
            Err(_) => eprintln!("connect hung"),
        }
        // The failed driver's port threads notice within their 100 ms read timeout.
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    panic!("could not connect and home in 10 attempts");
}

/// Many sweeps through a line that loses and garbles bytes, CRC off: ENDs, SWEEP replies and
/// RESEND replies get lost along the way (counted below). Each sweep completes with every
/// sample, and no reply tag is left pending.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_lost_end_and_lost_sweep_reply_without_crc_recover() {
    let sim = spawn(&[
        "--material",
        "diffuse-paper",
        "--speed",
        "1000",
        "--seed",
        "12",
        "--fault-drop",
        "0.03",
        "--fault-garble",
        "0.03",
    ]);
    let d = connect_lossy(&sim, lossy_config()).await;
    let mut ev = d.subscribe();
    let mut restarts = 0;
    for k in 0..16u64 {
        let p = path(k);
        let stream = d
            .sweep(p.clone())
            .await
            .unwrap_or_else(|e| panic!("sweep {k} did not start: {e}"));
        let (samples, events, err) = collect(stream).await;
        assert!(err.is_none(), "sweep {k}: {err:?}");
        let gaps: Vec<_> = events
            .iter()
            .filter(|e| matches!(e, SweepEvent::Gap { .. }))
            .collect();
        assert!(gaps.is_empty(), "sweep {k}: {gaps:?}");
        assert_complete(&samples, expected(&p));
        assert_eq!(d.pending_requests(), 0, "sweep {k} left reply tags pending");
        restarts += drain(&mut ev)
            .iter()
            .filter(|e| matches!(e, DeviceEvent::Retried { verb, .. } if verb == "SWEEP"))
            .count();
    }
    eprintln!("{restarts} segment restarts over 16 sweeps");
}

/// A consumer that walks away mid-sweep (the engine's event timeout) must not leave the
/// driver believing a sweep still runs: the next sweep starts.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_dropped_stream_frees_the_driver_for_the_next_sweep() {
    let sim = spawn(&[
        "--material",
        "diffuse-paper",
        "--speed",
        "100",
        "--seed",
        "3",
    ]);
    let d = connect(&sim, lossy_config()).await;
    d.home().await.unwrap();
    for k in 0..3u64 {
        let mut s = d.sweep(path(100 + k)).await.expect("sweep starts");
        // Take a few samples, then drop the stream.
        for _ in 0..5 {
            let _ = tokio::time::timeout(BOUND, s.next()).await.expect("sample");
        }
        drop(s);
    }
    let p = path(200);
    let (samples, _, err) = collect(d.sweep(p.clone()).await.expect("sweep starts")).await;
    assert!(err.is_none(), "{err:?}");
    assert_complete(&samples, expected(&p));
    // The last sweep's bookkeeping finishes on the driver's own tasks: wait for it (bounded).
    tokio::time::timeout(BOUND, async {
        while d.pending_requests() != 0 {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("reply tags left pending");
}

/// Samples that fell out of the device's replay buffer before the driver asked for them are
/// measured again: the driver stops the sweep and re-issues the segment from the first missing
/// index (as after a reset) instead of declaring a gap.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_samples_gone_from_the_replay_buffer_are_measured_again() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("sim.toml");
    std::fs::write(&cfg, "replay_samples = 16\n").unwrap();
    let p = path(7);
    let sim = spawn(&[
        "--material",
        "frosted-glass",
        "--speed",
        "1000",
        "--seed",
        "21",
        "--fault-drop",
        "0.01",
        "--config",
        cfg.to_str().unwrap(),
    ]);
    let d = connect(&sim, DriverConfig::default()).await;
    d.home().await.unwrap();
    let mut ev = d.subscribe();
    let (samples, events, err) = collect(d.sweep(p.clone()).await.unwrap()).await;
    assert!(err.is_none(), "{err:?}");
    let gaps: Vec<_> = events
        .iter()
        .filter(|e| matches!(e, SweepEvent::Gap { .. }))
        .collect();
    let restarts = drain(&mut ev)
        .iter()
        .filter(|e| matches!(e, DeviceEvent::Retried { verb, .. } if verb == "SWEEP"))
        .count();
    eprintln!("{restarts} segment restarts, {} gaps", gaps.len());
    assert!(
        restarts > 0,
        "the replay buffer never ran short: no restart exercised"
    );
    assert!(gaps.is_empty(), "{gaps:?}");
    assert_complete(&samples, expected(&p));
    assert_eq!(d.pending_requests(), 0);
}
