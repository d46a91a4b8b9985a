//! Shared by the hardware-in-the-loop tests: spawn `gonio-sim` on a real pty and connect the
//! driver to it over the serial transport, exactly as goniod talks to an instrument.
#![allow(dead_code)]

use goniod::acquisition::connect::SimProcess;
use goniod::device::driver::{Driver, DriverConfig};
use goniod::device::goniometer::{DeviceEvent, Goniometer, RangeMode, SweepEvent, SweepStream};
use goniod::device::transport::SerialTransport;
use goniod::device::RawSample;
use std::path::PathBuf;
use std::time::Duration;
use tokio::sync::broadcast;

/// Upper bound of every wait in these tests.
pub const BOUND: Duration = Duration::from_secs(60);

/// A running simulator; killed when dropped (also when a test fails).
pub struct Sim {
    _process: SimProcess,
    /// The pty slave path it printed.
    pub path: String,
}

/// `gonio-sim` next to the `goniod` binary cargo built for this test run.
pub fn sim_binary() -> PathBuf {
    let goniod = PathBuf::from(env!("CARGO_BIN_EXE_goniod"));
    let bin = goniod.with_file_name("gonio-sim");
    assert!(
        bin.exists(),
        "{} is missing: build it with `cargo build -p gonio-sim` (same profile as the tests), \
         or run the whole workspace (`cargo test --workspace`)",
        bin.display()
    );
    bin
}

/// Starts `gonio-sim ARGS` on a pty and waits (bounded) for its `pty PATH` line; the
/// simulator's later output keeps being drained.
pub fn spawn(args: &[&str]) -> Sim {
    let process = SimProcess::spawn(&sim_binary(), args).expect("cannot start gonio-sim");
    let path = process.pty.clone();
    Sim {
        _process: process,
        path,
    }
}

/// Dark counts per range: shutter closed, each range fixed in turn, one long read each.
/// Leaves the shutter open and the range on auto.
pub async fn measure_dark(
    g: &dyn Goniometer,
    integration_ms: f64,
) -> Result<Vec<f64>, goniod::device::DeviceError> {
    let ranges = g.detector_info().gains.len();
    g.set_shutter(false).await?;
    g.set_integration(integration_ms).await?;
    let mut dark = Vec::with_capacity(ranges);
    for r in 0..ranges {
        g.set_range(RangeMode::Fixed(r as u8)).await?;
        dark.push(g.read().await?.counts);
    }
    g.set_range(RangeMode::Auto).await?;
    g.set_shutter(true).await?;
    Ok(dark)
}

/// The driver over the real pty, with test-friendly (short but bounded) timeouts.
pub async fn connect(sim: &Sim, cfg: DriverConfig) -> Driver {
    let t = SerialTransport {
        path: sim.path.clone(),
        baud: 115_200,
    };
    tokio::time::timeout(BOUND, Driver::connect(Box::new(t), cfg))
        .await
        .expect("connect hung")
        .expect("connect failed")
}

/// Collects a whole sweep (bounded in time).
pub async fn collect(
    mut s: SweepStream,
) -> (
    Vec<RawSample>,
    Vec<SweepEvent>,
    Option<goniod::device::DeviceError>,
) {
    let mut samples = Vec::new();
    let mut other = Vec::new();
    let mut err = None;
    tokio::time::timeout(BOUND, async {
        while let Some(ev) = s.next().await {
            match ev {
                Ok(SweepEvent::Sample(x)) => samples.push(x),
                Ok(e) => other.push(e),
                Err(e) => {
                    err = Some(e);
                    break;
                }
            }
        }
    })
    .await
    .expect("sweep stream hung");
    (samples, other, err)
}

/// Everything already broadcast on `rx`.
pub fn drain(rx: &mut broadcast::Receiver<DeviceEvent>) -> Vec<DeviceEvent> {
    let mut v = Vec::new();
    loop {
        match rx.try_recv() {
            Ok(e) => v.push(e),
            Err(broadcast::error::TryRecvError::Lagged(_)) => continue,
            Err(_) => return v,
        }
    }
}

/// Asserts every sample arrived once, in order, with seq 0..n.
pub fn assert_complete(samples: &[RawSample], expected: u64) {
    assert_eq!(samples.len() as u64, expected, "sample count");
    for (k, s) in samples.iter().enumerate() {
        assert_eq!(s.seq, k as u64, "sample {k} out of order or duplicated");
    }
}
