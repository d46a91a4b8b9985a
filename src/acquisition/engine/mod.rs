//! The run engine: takes scans from the store, one at a time, and measures them on a
//! [`Goniometer`].
//!
//! * One device, one running scan: the engine is a single task; further scans wait in the
//!   store's FIFO (`queued` in id order).
//! * Every sweep segment is committed with its samples in one transaction, and that commit is
//!   the checkpoint. A scan found in a running-like state at start-up (the process died) is
//!   resumed from its committed segments, or waits `paused` for the operator, as
//!   [`ResumePolicy`] says; a scan that was `stopping` is finished as aborted.
//! * Shutdown stops the device at once and drops the unfinished segment; the scan keeps every
//!   committed segment and waits (`paused`, or `queued` under [`ResumePolicy::Auto`]).
//! * A segment commit the database refuses for a reason that can pass (PostgreSQL restarting
//!   or unreachable, disk full, I/O error, locked too long) does not stop the scan: the
//!   segment is held in memory and the scan keeps measuring, with the engine reporting itself
//!   degraded; held segments are committed in order, before any later one, as soon as the
//!   database takes writes (nothing lost, nothing doubled). When the bound
//!   ([`EngineConfig::outage_segments`], [`EngineConfig::outage_bytes`]) is reached, or
//!   another write cannot wait, the scan is suspended: the device stops, the shutter closes,
//!   and the engine tries again with backoff; once the held segments are committed the scan
//!   continues by itself. The engine itself never stops on such an error. A shutdown
//!   meanwhile drops the held segments (they are measured again on resume).
//! * On PostgreSQL the engine writes its instrument's scans only while the daemon holds the
//!   instrument's lock (`store::instrument`): lost with a server restart, it is taken again;
//!   if another daemon took the instrument meanwhile, the scan is suspended and nothing is
//!   measured until the lock is back.
//! * The shutter is open only while a segment is being measured.
//! * Pause takes effect at the next segment boundary; abort stops the device at once, drops
//!   the unfinished segment and keeps everything committed, with the reason.
//! * Suspenders pause the scan by themselves and resume it on recovery: lamp drift (the lamp
//!   monitor against the scan's reference), detector saturation, lost communication.
//! * Progress is counted in samples against a total fixed when the scan was submitted.
//! * Aborted and failed scans can be continued ([`continue_scan`]) as a new run.
//!
//! Where each part lives: [`config`] (tuning and the start-up policy), [`submission`]
//! (queueing a plan, continuing a stopped scan, forcing a stuck one out), [`handle`] (the
//! spawned engine), `queue` (the queue loop, start-up recovery, commands while idle), `scan`
//! (one scan's run: layout, calibration, order of segments, progress), `segment` (one segment
//! with its retries, commands and checkpoint), `sweep` (one sweep of a segment), `suspenders`
//! (suspension and recovery probes), `storage` (writes retried through a database outage),
//! `device_calls` (bounded device calls, homing, dark calibration).

pub mod config;
mod device_calls;
pub mod handle;
mod queue;
mod scan;
mod segment;
mod storage;
pub mod submission;
mod suspenders;
mod sweep;

pub use config::{EngineConfig, ResumePolicy, AWAITING_OPERATOR};
pub use handle::EngineHandle;
pub use submission::{continue_scan, force_stop, scan_plan, submit, Submission};

use super::kinematics::InstrumentModel;
use super::state::RunState;
use super::validate::Violation;
use crate::device::{DeviceError, Goniometer};
use crate::store::instrument::LockState;
use crate::store::{Store, StoreError};
use serde::{Deserialize, Serialize};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use thiserror::Error;
use tokio::sync::{mpsc, watch};

/// Errors of the engine and of scan submission.
#[derive(Debug, Error)]
pub enum EngineError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("plan rejected: {}", list(.0))]
    Invalid(Vec<Violation>),
    #[error("scan {scan}: stored plan is unreadable: {message}")]
    BadPlan { scan: i64, message: String },
    #[error("scan {scan} is {state}; only aborted or failed scans can be continued")]
    NotContinuable { scan: i64, state: String },
    #[error("device: {0}")]
    Device(#[from] DeviceError),
    #[error("calibration: {0}")]
    Calibration(#[from] super::calibration::CalibrationError),
    #[error("{0}")]
    Run(String),
}

fn list(v: &[Violation]) -> String {
    v.iter()
        .map(|x| x.to_string())
        .collect::<Vec<_>>()
        .join("; ")
}

/// Progress of the running scan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    pub scan: i64,
    pub state: RunState,
    /// Samples stored.
    pub done: u64,
    /// Samples the scan will have; fixed at submission.
    pub total: u64,
    /// Estimated seconds to go.
    pub eta_s: f64,
    /// Why the scan is in `state`, when the store could not be told (a storage outage).
    #[serde(default)]
    pub reason: Option<String>,
}

/// Operator requests to a running engine.
#[derive(Clone, Debug, PartialEq)]
pub enum RunCommand {
    /// Pause at the next segment boundary.
    Pause(i64),
    /// Resume a paused scan.
    Resume(i64),
    /// Stop now, keep the data, record why.
    Abort { scan: i64, reason: String },
    /// Leave at the next checkpoint; a running scan goes back to the queue and resumes at
    /// the next start.
    Shutdown,
}

/// How the engine ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Return when the queue is empty (the CLI).
    UntilIdle,
    /// Wait for new scans until [`RunCommand::Shutdown`] (the daemon).
    Forever,
}

/// The engine. Create with [`Engine::new`], then [`Engine::spawn`] or [`Engine::run`].
pub struct Engine {
    store: Store,
    dev: Arc<dyn Goniometer>,
    cfg: EngineConfig,
    commands: mpsc::Receiver<RunCommand>,
    command_tx: mpsc::Sender<RunCommand>,
    progress: watch::Sender<Option<Progress>>,
    degraded: watch::Sender<Option<String>>,
    /// Set by [`EngineHandle::send`] with [`RunCommand::Shutdown`], so waits that read no
    /// commands (storage retries) still see it.
    stopping: Arc<AtomicBool>,
    shutdown: bool,
    /// The daemon's hold on its instrument (PostgreSQL); `None`: nothing to hold.
    lock: Option<watch::Receiver<LockState>>,
    /// Segments measured but not yet taken by the database, oldest first (`storage`).
    held: storage::Held,
}

/// Why a scan stopped running.
enum Stop {
    Paused,
    Shutdown,
    Aborted(String),
    Failed(String),
    /// The database refused a write for a reason that can pass.
    Storage(StoreError),
    /// The scan cannot go on until the database takes its held segments or the instrument
    /// lock is back: the interruption's kind and its cause.
    Outage {
        kind: &'static str,
        cause: String,
    },
}

impl From<StoreError> for Stop {
    fn from(e: StoreError) -> Stop {
        if e.is_transient() {
            Stop::Storage(e)
        } else {
            Stop::Failed(format!("store: {e}"))
        }
    }
}

impl Engine {
    pub fn new(store: Store, dev: Arc<dyn Goniometer>, cfg: EngineConfig) -> Engine {
        let (command_tx, commands) = mpsc::channel(64);
        let (progress, _) = watch::channel(None);
        let (degraded, _) = watch::channel(None);
        Engine {
            store,
            dev,
            cfg,
            commands,
            command_tx,
            progress,
            degraded,
            stopping: Arc::new(AtomicBool::new(false)),
            shutdown: false,
            lock: None,
            held: storage::Held::default(),
        }
    }

    /// Makes the engine write its instrument's scans only while `lock` says the instrument is
    /// this daemon's (see `store::instrument`).
    pub fn with_instrument_lock(mut self, lock: watch::Receiver<LockState>) -> Engine {
        self.lock = Some(lock);
        self
    }

    /// The device's planning model.
    pub fn instrument(&self) -> InstrumentModel {
        InstrumentModel::of_device(self.dev.as_ref())
    }

    /// Runs the engine on its own task.
    pub fn spawn(self, mode: Mode) -> EngineHandle {
        let commands = self.command_tx.clone();
        let progress = self.progress.subscribe();
        let degraded = self.degraded.subscribe();
        let stopping = self.stopping.clone();
        let task = tokio::spawn(self.run(mode));
        EngineHandle {
            commands,
            progress,
            degraded,
            stopping,
            task,
        }
    }
}
