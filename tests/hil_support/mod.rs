//! Shared by the hardware-in-the-loop tests: spawn `gonio-sim` on a real pty and connect the
//! driver to it over the serial transport, exactly as goniod talks to an instrument.
#![allow(dead_code)]

use goniod::device::driver::{Driver, DriverConfig};
use goniod::device::goniometer::{DeviceEvent, SweepEvent, SweepStream};
use goniod::device::transport::SerialTransport;
use goniod::device::RawSample;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;
use tokio::sync::broadcast;

/// Upper bound of every wait in these tests.
pub const BOUND: Duration = Duration::from_secs(60);

/// A running simulator; killed when dropped (also when a test fails).
pub struct Sim {
    child: Child,
    /// The pty slave path it printed.
    pub path: String,
}

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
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

/// Starts `gonio-sim ARGS` on a pty and waits (bounded) for its `pty PATH` line.
pub fn spawn(args: &[&str]) -> Sim {
    let mut child = Command::new(sim_binary())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("cannot start gonio-sim");
    let stdout = child.stdout.take().expect("piped stdout");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = BufReader::new(stdout).read_line(&mut line);
        let _ = tx.send(line);
    });
    let line = rx
        .recv_timeout(Duration::from_secs(20))
        .expect("gonio-sim did not print its pty path within 20 s");
    let path = line
        .trim()
        .strip_prefix("pty ")
        .unwrap_or_else(|| panic!("unexpected first line from gonio-sim: {line:?}"))
        .to_string();
    Sim { child, path }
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
