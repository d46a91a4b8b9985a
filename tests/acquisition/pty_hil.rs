//! Hardware in the loop: the driver and `gonio-sim` over a real pseudo-terminal.

use crate::common;
use crate::hil_support;

use gonio_sim::instrument::{Instrument, InstrumentConfig};
use gonio_sim::material::preset;
use goniod::acquisition::calibration::{Calibration, MIN_COS};
use goniod::bsdf::geom::Dir;
use goniod::device::driver::DriverConfig;
use goniod::device::geometry::{AxisPositions, DetectorPos, SamplePose};
use goniod::device::goniometer::{
    DeviceError, Goniometer, SampleStatus, SweepEvent, SweepPath, SweepSegment,
};
use goniod::device::protocol::ErrorCode;
use hil_support::*;

fn pos(st: f64, sp: f64, dt: f64, dp: f64) -> AxisPositions {
    AxisPositions::from_array([st, sp, dt, dp])
}

/// Sweep segments along detector theta at several azimuths, ~3 degrees apart.
fn fan(phis: &[f64], t0: f64, t1: f64, speed: f64) -> Vec<SweepSegment> {
    phis.iter()
        .map(|&phi| SweepSegment {
            from: DetectorPos { theta: t0, phi },
            to: DetectorPos { theta: t1, phi },
            speed_deg_s: speed,
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pty_home_move_read_and_refusals() {
    let sim = spawn(&[
        "--material",
        "diffuse-paper",
        "--speed",
        "1000",
        "--seed",
        "3",
    ]);
    let d = connect(&sim, DriverConfig::default()).await;
    let id = d.identity();
    assert_eq!((id.model.as_str(), id.protocol), ("pgII-sim", 1));
    assert_eq!(d.kinematics().axes.len(), 4);
    assert_eq!(d.detector_info().gains.len(), 8);

    // Before homing the device refuses moves with a clear code.
    let e = d.move_to(pos(10.0, 0.0, 90.0, 0.0)).await.unwrap_err();
    assert_eq!(e.code(), Some(ErrorCode::NotHomed), "{e}");

    d.home().await.unwrap();
    let st = d.status().await.unwrap();
    assert!(st.homed);
    let target = pos(30.0, 15.0, 60.0, 180.0);
    let got = d.move_to(target).await.unwrap();
    assert_eq!(got, target);
    assert_eq!(d.status().await.unwrap().positions, target);

    // Soft limits are checked before motion, and the message names the axis.
    let e = d.move_to(pos(30.0, 15.0, 200.0, 180.0)).await.unwrap_err();
    assert_eq!(e.code(), Some(ErrorCode::SoftLimit));
    assert!(e.to_string().contains("dt"), "{e}");
    assert_eq!(d.status().await.unwrap().positions, target);

    // Shutter closed: dark signal only; open: the paper's diffuse signal, far above dark.
    d.set_integration(100.0).await.unwrap();
    d.set_shutter(false).await.unwrap();
    let dark = d.read().await.unwrap();
    d.set_shutter(true).await.unwrap();
    let lit = d.read().await.unwrap();
    assert_eq!(lit.status, SampleStatus::Ok);
    assert!(dark.counts > 0.0 && dark.counts < 100.0, "{dark:?}");
    assert!(
        lit.range > 0 || lit.counts > 10.0 * dark.counts,
        "{lit:?} vs {dark:?}"
    );
    let lamp = d.lamp().await.unwrap();
    assert!(lamp.current_a > 0.0);

    // Moves in RADIANCE vectors land on the same axes the geometry module defines.
    let i = goniod::bsdf::geom::Angles::new(40.0, 30.0).dir();
    let o = goniod::bsdf::geom::Angles::new(50.0, 200.0).dir();
    let p = d.move_to_dirs(i, o).await.unwrap();
    assert!(p.incident().angle_to(i) < 1e-9 && p.outgoing().angle_to(o) < 1e-9);
}

/// A full sweep: every sample once, in order; calibrated values match the blurred material
/// within the device's own noise model.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pty_sweep_is_complete_and_calibrates_to_the_blurred_material() {
    // Near the specular/transmitted peaks, 3 degrees apart.
    calibrated_sweep("frosted-glass", "11", &[180.0, 177.0, 174.0, 171.0]).await;
    // Anisotropic: the lobe is bent out of the plane of incidence; paths all round.
    let all_round: Vec<f64> = (0..12).map(|k| 30.0 * k as f64).collect();
    calibrated_sweep("redirecting-film", "12", &all_round).await;
}

async fn calibrated_sweep(material: &str, seed: &str, phis: &[f64]) {
    let sim = spawn(&["--material", material, "--speed", "1000", "--seed", seed]);
    let d = connect(&sim, DriverConfig::default()).await;
    d.home().await.unwrap();
    let info = d.detector_info();
    let dark = measure_dark(&d, 1000.0).await.unwrap();
    let lamp = d.lamp().await.unwrap().current_a;
    let cal = Calibration::new(&info, dark, lamp).unwrap();

    let sample = SamplePose {
        theta: 30.0,
        phi: 0.0,
    };
    let path = SweepPath {
        plan: 42,
        sample,
        segments: fan(phis, 5.0, 180.0, 150.0),
        rate_hz: 1000.0,
    };
    let expected: u64 = path
        .segments
        .iter()
        .map(|s| s.sample_count(path.rate_hz) as u64)
        .sum();
    let stream = d.sweep(path.clone()).await.unwrap();
    let (samples, events, err) = collect(stream).await;
    assert!(err.is_none(), "{err:?}");
    assert_complete(&samples, expected);
    let ends: Vec<_> = events
        .iter()
        .filter(|e| matches!(e, SweepEvent::SegmentEnd { .. }))
        .collect();
    assert_eq!(ends.len(), phis.len());
    assert!(matches!(events.last(), Some(SweepEvent::End { samples: n, .. }) if *n == expected));
    assert!(!events.iter().any(|e| matches!(e, SweepEvent::Gap { .. })));

    let m = preset(material).unwrap();
    let inst = Instrument::new(InstrumentConfig::default());
    let incident: Dir = sample.incident();
    let mut z = Vec::new();
    let mut ranges = std::collections::BTreeSet::new();
    for s in &samples {
        if s.status != SampleStatus::Ok {
            continue;
        }
        let o = s.outgoing_dir();
        // Grazing directions are clamped to MIN_COS by the calibration: not a test of it.
        if o.z().abs() <= MIN_COS {
            continue;
        }
        let truth = inst.blurred(&m, incident, o);
        let (Ok(f), Some(sd)) = (
            cal.bsdf(s.signal, s.range, o),
            cal.sigma(&info, truth, s.range, o),
        ) else {
            continue;
        };
        ranges.insert(s.range);
        z.push((f - truth) / sd);
    }
    assert!(z.len() as f64 > 0.9 * expected as f64, "{} usable", z.len());
    let mean = z.iter().sum::<f64>() / z.len() as f64;
    let within = z.iter().filter(|v| v.abs() < 4.0).count() as f64 / z.len() as f64;
    println!(
        "{material}: z n={} mean={mean:.4} |z|<4: {:.4} ranges {ranges:?}",
        z.len(),
        within
    );
    assert!(mean.abs() < 0.1, "mean z {mean}");
    assert!(within >= 0.99, "only {within} within |z| < 4");
    assert!(
        ranges.len() >= 2,
        "autorange never changed range: {ranges:?}"
    );
}

/// A mirror-like material: the brightest sample is at the mirror direction of the incident
/// vector, for a sample rotated in both axes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_mirror_peak_is_at_the_mirror_direction() {
    let sim = spawn(&["--material", "mirror", "--speed", "1000", "--seed", "5"]);
    let d = connect(&sim, DriverConfig::default()).await;
    d.home().await.unwrap();
    let info = d.detector_info();
    let dark = measure_dark(&d, 200.0).await.unwrap();
    let lamp = d.lamp().await.unwrap().current_a;
    let cal = Calibration::new(&info, dark, lamp).unwrap();
    for (st, sp) in [(25.0, 0.0), (40.0, 70.0)] {
        let sample = SamplePose { theta: st, phi: sp };
        let incident = sample.incident();
        // Scan a patch of detector positions around the expected peak, finely.
        let phis: Vec<f64> = (0..9).map(|k| 178.0 + 0.5 * k as f64).collect();
        let path = SweepPath {
            plan: 7,
            sample,
            segments: fan(&phis, 2.0 * st - 4.0, 2.0 * st + 4.0, 50.0),
            rate_hz: 1000.0,
        };
        let (samples, _, err) = collect(d.sweep(path).await.unwrap()).await;
        assert!(err.is_none(), "{err:?}");
        let best = samples
            .iter()
            .filter_map(|s| {
                cal.bsdf(s.signal, s.range, s.outgoing_dir())
                    .ok()
                    .map(|f| (f, s.outgoing_dir()))
            })
            .max_by(|a, b| a.0.total_cmp(&b.0))
            .unwrap();
        let miss = best.1.angle_to(incident.mirrored()).to_degrees();
        println!(
            "sample ({st}, {sp}): peak {:.1}/sr, {miss:.3} deg from mirror",
            best.0
        );
        assert!(miss < 0.3, "peak {miss} deg from the mirror direction");
    }
}

/// `STOP` ends a sweep early with a clear error, after delivering what was measured in order.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pty_stop_ends_a_sweep_cleanly() {
    let sim = spawn(&["--material", "diffuse-paper", "--speed", "1", "--seed", "2"]);
    let d = connect(&sim, DriverConfig::default()).await;
    // Homing at real speed takes a few seconds on this simulated instrument.
    d.home().await.unwrap();
    let path = SweepPath {
        plan: 1,
        sample: SamplePose {
            theta: 20.0,
            phi: 0.0,
        },
        segments: fan(&[180.0], 10.0, 170.0, 20.0),
        rate_hz: 200.0,
    };
    let mut stream = d.sweep(path).await.unwrap();
    // Stop once the sweep is under way (its first sample is in), however long that takes;
    // the sweep itself lasts 8 s.
    let mut samples = Vec::new();
    while samples.is_empty() {
        match tokio::time::timeout(BOUND, stream.next()).await {
            Ok(Some(Ok(SweepEvent::Sample(s)))) => samples.push(s),
            Ok(Some(Ok(_))) => {}
            other => panic!("no first sample: {other:?}"),
        }
    }
    d.stop().await.unwrap();
    let (rest, _, err) = collect(stream).await;
    assert!(matches!(err, Some(DeviceError::Stopped(_))), "{err:?}");
    samples.extend(rest);
    assert!(
        samples.len() < 1601,
        "{} samples: not stopped",
        samples.len()
    );
    for (k, s) in samples.iter().enumerate() {
        assert_eq!(s.seq, k as u64);
    }
}

/// Any LBNL XML file is a material: the simulator evaluates it through the core's reader, and
/// a calibrated single read matches the blurred XML BSDF.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_xml_material_reads_back_calibrated() {
    let Some(dir) = common::shared_xml("hil_xml_material_reads_back_calibrated") else {
        return;
    };
    let xml = dir.join("fabric-klems-measured.xml");
    let xml_s = xml.to_string_lossy().to_string();
    let sim = spawn(&["--material", &xml_s, "--speed", "1000", "--seed", "9"]);
    let d = connect(&sim, DriverConfig::default()).await;
    d.home().await.unwrap();
    let cal = Calibration::new(
        &d.detector_info(),
        measure_dark(&d, 1000.0).await.unwrap(),
        d.lamp().await.unwrap().current_a,
    )
    .unwrap();
    let m = gonio_sim::material::load(&xml).unwrap();
    let inst = Instrument::new(InstrumentConfig::default());
    d.set_integration(1000.0).await.unwrap();
    // Transmission through the fabric at two geometries, and one reflection.
    for (st, dt, dp) in [(20.0, 180.0, 0.0), (40.0, 170.0, 90.0), (30.0, 50.0, 180.0)] {
        let p = d.move_to(pos(st, 0.0, dt, dp)).await.unwrap();
        let r = d.read().await.unwrap();
        let o = p.outgoing();
        let f = cal.bsdf(r.counts, r.range, o).unwrap();
        let truth = inst.blurred(&m, p.incident(), o);
        println!(
            "{p:?}: measured {f:.5}, blurred XML {truth:.5}, range {}",
            r.range
        );
        assert!(truth > 1e-4, "geometry chosen where the fabric has signal");
        // A 1 s read averages 1000 DAQ periods: noise ~0.1 %, so 1 % is a tight check.
        assert!(
            (f - truth).abs() <= 0.01 * truth + 1e-5,
            "{p:?}: measured {f}, blurred XML {truth}"
        );
    }
}

/// The same protocol over TCP on loopback (`gonio-sim --tcp`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_tcp_transport_speaks_the_same_protocol() {
    use std::io::{BufRead, BufReader};
    let mut child = std::process::Command::new(sim_binary())
        .args(["--tcp", "127.0.0.1:0", "--speed", "1000"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    struct Kill(std::process::Child);
    impl Drop for Kill {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let _guard = Kill(child);
    let addr = line.trim().strip_prefix("tcp ").unwrap().to_string();
    let t = goniod::device::transport::TcpTransport { addr };
    let d = tokio::time::timeout(
        BOUND,
        goniod::device::Driver::connect(Box::new(t), DriverConfig::default()),
    )
    .await
    .unwrap()
    .unwrap();
    d.home().await.unwrap();
    let path = SweepPath {
        plan: 2,
        sample: SamplePose {
            theta: 10.0,
            phi: 0.0,
        },
        segments: fan(&[180.0, 177.0], 20.0, 60.0, 100.0),
        rate_hz: 1000.0,
    };
    let n: u64 = path
        .segments
        .iter()
        .map(|s| s.sample_count(1000.0) as u64)
        .sum();
    let (samples, _, err) = collect(d.sweep(path).await.unwrap()).await;
    assert!(err.is_none(), "{err:?}");
    assert_complete(&samples, n);
}

/// The in-memory transport runs the same driver against an in-process simulator.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_memory_transport_runs_in_process() {
    let (t, peer) = goniod::device::MemoryTransport::pair();
    let cfg = gonio_sim::device::SimConfig {
        speed: 1000.0,
        ..Default::default()
    };
    gonio_sim::server::serve_memory(peer, cfg, preset("clear-glass").unwrap());
    let d = goniod::device::Driver::connect(Box::new(t), DriverConfig::default())
        .await
        .unwrap();
    d.home().await.unwrap();
    // The device powers up with the shutter closed.
    d.set_shutter(true).await.unwrap();
    let path = SweepPath {
        plan: 3,
        sample: SamplePose {
            theta: 0.0,
            phi: 0.0,
        },
        segments: fan(&[0.0], 170.0, 180.0, 10.0),
        rate_hz: 1000.0,
    };
    let n = path.segments[0].sample_count(1000.0) as u64;
    let (samples, _, err) = collect(d.sweep(path).await.unwrap()).await;
    assert!(err.is_none(), "{err:?}");
    assert_complete(&samples, n);
    // Clear glass: the straight-through peak is by far the brightest sample.
    let peak = samples
        .iter()
        .max_by(|a, b| {
            (a.signal * 10f64.powi(a.range as i32))
                .total_cmp(&(b.signal * 10f64.powi(b.range as i32)))
        })
        .unwrap();
    assert!(peak.detector.theta > 179.0, "{:?}", peak.detector);
}

/// At 115200 baud the line carries ~230 samples/s, below the 1 kHz DAQ: the device slows the
/// sweep and says so, and still every sample arrives once, in order.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pty_back_pressure_slows_the_sweep_and_loses_nothing() {
    let sim = spawn(&[
        "--material",
        "diffuse-paper",
        "--speed",
        "1000",
        "--baud",
        "115200",
    ]);
    let d = connect(&sim, DriverConfig::default()).await;
    d.home().await.unwrap();
    d.set_shutter(true).await.unwrap();
    let mut ev = d.subscribe();
    let path = SweepPath {
        plan: 4,
        sample: SamplePose {
            theta: 45.0,
            phi: 0.0,
        },
        segments: fan(&[180.0], 10.0, 40.0, 100.0),
        rate_hz: 1000.0,
    };
    let n = path.segments[0].sample_count(1000.0) as u64;
    let t = std::time::Instant::now();
    let (samples, _, err) = collect(d.sweep(path).await.unwrap()).await;
    assert!(err.is_none(), "{err:?}");
    assert_complete(&samples, n);
    let events = drain(&mut ev);
    assert!(
        events
            .iter()
            .any(|e| matches!(e, goniod::device::DeviceEvent::Throttled { .. })),
        "{events:?}"
    );
    // 301 lines of ~50 bytes at 11520 bytes/s cannot take less than ~1.3 s.
    assert!(t.elapsed().as_secs_f64() > 1.0, "{:?}", t.elapsed());
}
