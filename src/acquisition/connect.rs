//! Connecting the engine to an instrument: a serial device (a pgII, or a `gonio-sim` pty)
//! through the device driver, or a `gonio-sim` child process started for the occasion.
//!
//! The simulator is always reached over a real pseudo-terminal, so a run against it exercises
//! exactly the driver code that runs against hardware.

use crate::device::driver::{Driver, DriverConfig};
use crate::device::transport::SerialTransport;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use thiserror::Error;

/// Why an instrument could not be reached.
#[derive(Debug, Error)]
pub enum ConnectError {
    #[error("cannot start the simulator {path}: {source}")]
    Spawn {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("the simulator did not announce its pty within {0:?}: {1}")]
    NoPty(Duration, String),
    #[error("device {path}: {source}")]
    Device {
        path: String,
        #[source]
        source: crate::device::DeviceError,
    },
}

/// A `gonio-sim` child process serving a pty (or TCP). Killed when dropped.
///
/// This is the one way goniod, its benchmarks and its tests start the simulator: the first
/// stdout line announces the endpoint, and a helper thread keeps draining stdout afterwards so
/// the simulator never blocks on a full pipe.
pub struct SimProcess {
    child: Child,
    /// The pty slave path (or, from [`SimProcess::spawn_tcp`], the TCP address) the simulator
    /// printed.
    pub pty: String,
}

impl SimProcess {
    /// Starts `exe` with `args` and waits (bounded) for its `pty <path>` line.
    pub fn spawn<S: AsRef<std::ffi::OsStr>>(
        exe: &Path,
        args: &[S],
    ) -> Result<SimProcess, ConnectError> {
        Self::spawn_announcing(exe, args, "pty ")
    }

    /// Starts `exe` with `args` (which must include `--tcp ADDR`) and waits (bounded) for its
    /// `tcp <addr>` line.
    pub fn spawn_tcp<S: AsRef<std::ffi::OsStr>>(
        exe: &Path,
        args: &[S],
    ) -> Result<SimProcess, ConnectError> {
        Self::spawn_announcing(exe, args, "tcp ")
    }

    fn spawn_announcing<S: AsRef<std::ffi::OsStr>>(
        exe: &Path,
        args: &[S],
        prefix: &str,
    ) -> Result<SimProcess, ConnectError> {
        let mut child = Command::new(exe)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|source| ConnectError::Spawn {
                path: exe.to_path_buf(),
                source,
            })?;
        let limit = Duration::from_secs(20);
        let Some(out) = child.stdout.take() else {
            let _ = child.kill();
            return Err(ConnectError::NoPty(limit, "no stdout".into()));
        };
        // Read the first line on a helper thread so the wait is bounded.
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut line = String::new();
            let mut r = BufReader::new(out);
            let res = r.read_line(&mut line).map(|_| line);
            let _ = tx.send(res);
            // Keep draining so the simulator never blocks on a full pipe.
            let mut sink = String::new();
            while matches!(r.read_line(&mut sink), Ok(n) if n > 0) {
                sink.clear();
            }
        });
        let started = Instant::now();
        let line = match rx.recv_timeout(limit) {
            Ok(Ok(l)) => l,
            Ok(Err(e)) => {
                let _ = child.kill();
                return Err(ConnectError::NoPty(started.elapsed(), e.to_string()));
            }
            Err(_) => {
                let _ = child.kill();
                return Err(ConnectError::NoPty(limit, "timed out".into()));
            }
        };
        match line.trim().strip_prefix(prefix) {
            Some(p) => Ok(SimProcess {
                child,
                pty: p.trim().to_string(),
            }),
            None => {
                let _ = child.kill();
                Err(ConnectError::NoPty(
                    started.elapsed(),
                    format!("first line was {:?}", line.trim()),
                ))
            }
        }
    }

    /// Whether the child has exited (without waiting).
    pub fn try_wait(&mut self) -> std::io::Result<Option<std::process::ExitStatus>> {
        self.child.try_wait()
    }

    /// The child's process id.
    pub fn id(&self) -> u32 {
        self.child.id()
    }
}

impl Drop for SimProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The `gonio-sim` binary next to `goniod_exe` (cargo puts workspace binaries together).
pub fn sim_next_to(goniod_exe: &Path) -> PathBuf {
    let dir = goniod_exe.parent().unwrap_or(Path::new("."));
    let direct = dir.join("gonio-sim");
    if direct.exists() {
        return direct;
    }
    // Test binaries live in target/<profile>/deps; the binaries one level up.
    dir.parent()
        .map(|p| p.join("gonio-sim"))
        .filter(|p| p.exists())
        .unwrap_or(direct)
}

/// Connects the driver to a serial device (pty or real port).
pub async fn connect_serial(path: &str, baud: u32) -> Result<Driver, ConnectError> {
    let t = SerialTransport {
        path: path.to_string(),
        baud,
    };
    Driver::connect(Box::new(t), DriverConfig::default())
        .await
        .map_err(|source| ConnectError::Device {
            path: path.to_string(),
            source,
        })
}
