//! Fault injection over a real pty: for each fault the driver recovers and reports it, or
//! fails with a clear error. No hang (every wait is bounded), no panic, no lost or duplicated
//! sample.

use crate::hil_support;

use goniod::device::driver::{Driver, DriverConfig};
use goniod::device::geometry::{Axis, AxisPositions, DetectorPos, SamplePose};
use goniod::device::goniometer::{
    DeviceEvent, Goniometer, SampleStatus, SweepEvent, SweepPath, SweepSegment,
};
use goniod::device::protocol::ErrorCode;
use goniod::device::RawSample;
use hil_support::*;
use std::time::Duration;

fn path(plan: u64) -> SweepPath {
    SweepPath {
        plan,
        sample: SamplePose {
            theta: 30.0,
            phi: 0.0,
        },
        segments: [180.0, 177.0, 174.0]
            .iter()
            .map(|&phi| SweepSegment {
                from: DetectorPos { theta: 5.0, phi },
                to: DetectorPos { theta: 175.0, phi },
                speed_deg_s: 150.0,
            })
            .collect(),
        rate_hz: 1000.0,
    }
}

/// Device events from `ev` until `done` holds for all of them so far (bounded by `BOUND`): a
/// reply that arrives late on a loaded machine is waited for, not raced with a sleep.
async fn events_until(
    ev: &mut tokio::sync::broadcast::Receiver<DeviceEvent>,
    done: impl Fn(&[DeviceEvent]) -> bool,
) -> Vec<DeviceEvent> {
    let mut events = drain(ev);
    let deadline = tokio::time::Instant::now() + BOUND;
    while !done(&events) {
        match tokio::time::timeout_at(deadline, ev.recv()).await {
            Ok(Ok(e)) => events.push(e),
            Ok(Err(tokio::sync::broadcast::error::RecvError::Lagged(_))) => {}
            Ok(Err(_)) | Err(_) => break,
        }
    }
    events
}

fn expected(p: &SweepPath) -> u64 {
    p.segments
        .iter()
        .map(|s| s.sample_count(p.rate_hz) as u64)
        .sum()
}

async fn homed(args: &[&str], cfg: DriverConfig) -> (Sim, Driver) {
    let sim = spawn(args);
    let d = connect(&sim, cfg).await;
    d.home().await.expect("home");
    d.set_shutter(true).await.expect("shutter");
    (sim, d)
}

/// A clean reference sweep from the same seed, to compare faulty runs against.
async fn reference(material: &str, seed: &str, p: &SweepPath) -> Vec<RawSample> {
    let (_sim, d) = homed(
        &["--material", material, "--speed", "1000", "--seed", seed],
        DriverConfig::default(),
    )
    .await;
    let (s, _, err) = collect(d.sweep(p.clone()).await.unwrap()).await;
    assert!(err.is_none(), "{err:?}");
    s
}

fn same_values(a: &[RawSample], b: &[RawSample]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert_eq!(
            (x.seq, x.segment, x.index, x.signal, x.range, x.detector),
            (y.seq, y.segment, y.index, y.signal, y.range, y.detector)
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_reset_mid_sweep_recovers_and_resumes_exactly() {
    let p = path(9);
    let clean = reference("diffuse-paper", "4", &p).await;
    let (_sim, d) = homed(
        &[
            "--material",
            "diffuse-paper",
            "--speed",
            "1000",
            "--seed",
            "4",
            "--fault-reset-after",
            "1200",
        ],
        DriverConfig::default(),
    )
    .await;
    let mut ev = d.subscribe();
    let (samples, events, err) = collect(d.sweep(p.clone()).await.unwrap()).await;
    assert!(err.is_none(), "{err:?}");
    assert_complete(&samples, expected(&p));
    // A resumed scan reproduces exactly: each sample is a pure function of its index.
    same_values(&samples, &clean);
    let interrupted: Vec<_> = events
        .iter()
        .filter(|e| matches!(e, SweepEvent::Interrupted { .. }))
        .collect();
    assert_eq!(interrupted.len(), 1, "{events:?}");
    let dev_events = drain(&mut ev);
    assert!(
        dev_events.contains(&DeviceEvent::Reset { recovered: true }),
        "{dev_events:?}"
    );
    let st = d.status().await.unwrap();
    assert!(st.homed && st.shutter_open, "settings not restored: {st:?}");
    // The data are real signal, not dark: the diffuse paper is far above the dark floor.
    assert!(samples.iter().filter(|s| s.range > 0).count() > samples.len() / 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_dropped_and_garbled_bytes_are_resent_not_lost() {
    let p = path(10);
    let clean = reference("frosted-glass", "8", &p).await;
    let (_sim, d) = homed(
        &[
            "--material",
            "frosted-glass",
            "--speed",
            "1000",
            "--seed",
            "8",
            "--fault-drop",
            "0.01",
            "--fault-garble",
            "0.01",
        ],
        DriverConfig::default(),
    )
    .await;
    let mut ev = d.subscribe();
    let (samples, events, err) = collect(d.sweep(p.clone()).await.unwrap()).await;
    assert!(err.is_none(), "{err:?}");
    let gaps: u64 = events
        .iter()
        .map(|e| match e {
            SweepEvent::Gap { count, .. } => *count as u64,
            _ => 0,
        })
        .sum();
    assert_eq!(
        gaps, 0,
        "every damaged sample should be recovered by RESEND"
    );
    assert_complete(&samples, expected(&p));
    same_values(&samples, &clean);
    let bad = drain(&mut ev)
        .iter()
        .filter(|e| matches!(e, DeviceEvent::BadLine(_)))
        .count();
    assert!(bad > 10, "only {bad} damaged lines reported");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_delayed_replies_are_retried_and_stale_ones_dropped() {
    let cfg = DriverConfig {
        reply_timeout: Duration::from_millis(300),
        // A chain of delayed replies fails only if every attempt is delayed: 0.2^6.
        retries: 5,
        ..DriverConfig::default()
    };
    let (_sim, d) = homed(
        &[
            "--material",
            "diffuse-paper",
            "--speed",
            "1000",
            "--seed",
            "6",
            "--fault-delay",
            "0.2",
            "--fault-delay-ms",
            "450",
        ],
        cfg,
    )
    .await;
    let mut ev = d.subscribe();
    for _ in 0..30 {
        let s = d.status().await.expect("status despite delays");
        assert!(s.homed);
    }
    let events = events_until(&mut ev, |e| {
        e.iter().any(|e| matches!(e, DeviceEvent::Retried { .. }))
            && e.iter()
                .any(|e| matches!(e, DeviceEvent::StaleReply { .. }))
    })
    .await;
    assert!(
        events
            .iter()
            .any(|e| matches!(e, DeviceEvent::Retried { .. })),
        "{events:?}"
    );
    assert!(
        events
            .iter()
            .any(|e| matches!(e, DeviceEvent::StaleReply { .. })),
        "{events:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_stall_and_limit_switch_fail_clearly() {
    let (_sim, d) = homed(
        &[
            "--material",
            "diffuse-paper",
            "--speed",
            "1000",
            "--fault-stall-move",
            "1",
            "--fault-limit-move",
            "2",
        ],
        DriverConfig::default(),
    )
    .await;
    let mut ev = d.subscribe();
    let target = AxisPositions::from_array([20.0, 0.0, 40.0, 180.0]);
    let e = d.move_to(target).await.unwrap_err();
    assert_eq!(e.code(), Some(ErrorCode::Stall), "{e}");
    assert!(e.to_string().contains("stall"), "{e}");
    let e = d.move_to(target).await.unwrap_err();
    assert_eq!(e.code(), Some(ErrorCode::LimitSwitch), "{e}");
    assert!(e.to_string().contains("home"), "{e}");
    // The limit switch un-homes the axes; after homing, moves work again.
    let e = d.move_to(target).await.unwrap_err();
    assert_eq!(e.code(), Some(ErrorCode::NotHomed));
    d.home().await.unwrap();
    assert_eq!(d.move_to(target).await.unwrap(), target);
    let events = events_until(&mut ev, |e| {
        e.contains(&DeviceEvent::LimitHit(Axis::DetTheta))
            && e.iter().any(|e| {
                matches!(
                    e,
                    DeviceEvent::Fault {
                        code: ErrorCode::Stall,
                        ..
                    }
                )
            })
    })
    .await;
    assert!(
        events.contains(&DeviceEvent::LimitHit(Axis::DetTheta)),
        "{events:?}"
    );
    assert!(
        events.iter().any(|e| matches!(
            e,
            DeviceEvent::Fault {
                code: ErrorCode::Stall,
                ..
            }
        )),
        "{events:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_over_range_is_flagged_never_dropped() {
    let (_sim, d) = homed(
        &[
            "--material",
            "diffuse-paper",
            "--speed",
            "1000",
            "--fault-overrange",
            "0.02",
            "--fault-overrange-read",
            "1",
        ],
        DriverConfig::default(),
    )
    .await;
    let e = d.read().await.unwrap_err();
    assert_eq!(e.code(), Some(ErrorCode::OverRange), "{e}");
    assert!(d.read().await.is_ok());
    let p = path(3);
    let (samples, _, err) = collect(d.sweep(p.clone()).await.unwrap()).await;
    assert!(err.is_none(), "{err:?}");
    assert_complete(&samples, expected(&p));
    let sat = samples
        .iter()
        .filter(|s| s.status == SampleStatus::Saturated)
        .count();
    assert!(sat > 20, "{sat} saturated samples");
    assert!(samples
        .iter()
        .filter(|s| s.status == SampleStatus::Saturated)
        .all(|s| s.range == 7));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_lamp_drift_is_reported() {
    let (_sim, d) = homed(
        &[
            "--material",
            "diffuse-paper",
            "--speed",
            "1000",
            "--fault-lamp-drift",
            "2.0",
        ],
        DriverConfig::default(),
    )
    .await;
    let mut ev = d.subscribe();
    let p = path(5);
    let (samples, events, err) = collect(d.sweep(p.clone()).await.unwrap()).await;
    assert!(err.is_none(), "{err:?}");
    assert_complete(&samples, expected(&p));
    let Some(SweepEvent::End {
        lamp_start_a,
        lamp_end_a,
        ..
    }) = events.last()
    else {
        panic!("no End event: {events:?}");
    };
    assert!(lamp_end_a > lamp_start_a);
    let events = drain(&mut ev);
    assert!(
        events
            .iter()
            .any(|e| matches!(e, DeviceEvent::LampDrift { .. })),
        "{events:?}"
    );
}

/// A device that goes silent mid-sweep (killed) ends the stream with an error, bounded in time.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_dead_device_fails_within_bounds() {
    let cfg = DriverConfig {
        reply_timeout: Duration::from_millis(300),
        sweep_idle: Duration::from_millis(300),
        retries: 1,
        ..DriverConfig::default()
    };
    let (sim, d) = homed(
        &[
            "--material",
            "diffuse-paper",
            "--speed",
            "1",
            "--baud",
            "115200",
        ],
        cfg,
    )
    .await;
    let stream = d.sweep(path(1)).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    drop(sim);
    let t = std::time::Instant::now();
    let (samples, _, err) = collect(stream).await;
    assert!(
        err.is_some(),
        "a dead device must end the sweep with an error"
    );
    assert!(t.elapsed() < Duration::from_secs(20), "{:?}", t.elapsed());
    for (k, s) in samples.iter().enumerate() {
        assert_eq!(s.seq, k as u64);
    }
}
