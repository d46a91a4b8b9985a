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
//! * A write the database refuses for a reason that can pass (disk full, I/O error, locked
//!   too long) suspends the scan: the device stops, the shutter closes, the engine reports
//!   itself degraded and tries again with backoff; once a write succeeds the scan continues by
//!   itself from its last committed segment. The engine itself never stops on such an error.
//! * The shutter is open only while a segment is being measured.
//! * Pause takes effect at the next segment boundary; abort stops the device at once, drops
//!   the unfinished segment and keeps everything committed, with the reason.
//! * Suspenders pause the scan by themselves and resume it on recovery: lamp drift (the lamp
//!   monitor against the scan's reference), detector saturation, lost communication.
//! * Progress is counted in samples against a total fixed when the scan was submitted.
//! * Aborted and failed scans can be continued ([`continue_scan`]) as a new run.

use super::calibration::Calibration;
use super::check::check;
use super::duration::{self, home_position, DurationModel};
use super::kinematics::InstrumentModel;
use super::path::{self, BlockLayout, Pass, Segment};
use super::peak::find_peak;
use super::plan::{PlanFormat, RangeSetting, ScanPlan};
use super::state::RunState;
use super::validate::Violation;
use crate::bsdf::Hemisphere;
use crate::device::{
    AxisPositions, DeviceError, Goniometer, RangeMode, SampleStatus, SweepEvent, SweepPath,
};
use crate::store::codec::{StoredSample, FLAG_BLIND, FLAG_SATURATED};
use crate::store::pabopto_io::Block;
use crate::store::{NewScan, ScanRecord, ScanSource, SegmentRow, Store, StoreError};
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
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

/// Tuning of suspenders and watchdogs.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EngineConfig {
    /// Relative lamp-monitor deviation from the scan's reference that suspends a scan.
    pub lamp_tolerance: f64,
    /// Deviation the lamp must come back within before the scan resumes (hysteresis).
    pub lamp_recover: f64,
    /// How often a suspended scan probes for recovery.
    pub suspend_poll: Duration,
    /// A scan suspended for longer than this fails (with the reason recorded).
    pub max_suspend: Duration,
    /// Re-sweeps of one segment that saturated before its saturated samples are kept
    /// (flagged): a peak brighter than the top range saturates every time.
    pub saturation_retries: u32,
    /// Re-sweeps of one segment after communication problems before the scan fails.
    pub comms_retries: u32,
    /// Longest silence between two sweep events before the engine treats the link as lost.
    pub event_timeout: Duration,
    /// Bound on any single non-sweep device call.
    pub call_timeout: Duration,
    /// Operator recorded with new runs.
    pub operator: Option<String>,
    /// What happens at start-up to a scan a previous process left unfinished.
    pub resume: ResumePolicy,
    /// Longest wait between two attempts to write to a database that refused a write.
    pub storage_retry_max: Duration,
    /// Device seconds per wall second, for the live ETA (see [`super::duration`]).
    pub clock_factor: f64,
    /// This engine's instrument: it resumes and measures only that instrument's scans (on
    /// SQLite also those that name none, from before scans recorded it). `None`: every scan.
    pub instrument: Option<String>,
}

/// What the engine does at start-up with a scan the previous process left unfinished.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ResumePolicy {
    /// It waits `paused` with [`AWAITING_OPERATOR`] as its reason; nothing moves until the
    /// operator resumes it.
    #[default]
    Ask,
    /// It resumes from its last checkpoint by itself.
    Auto,
}

/// The reason a scan that waits for the operator after a restart or shutdown carries.
pub const AWAITING_OPERATOR: &str = "awaiting operator";

impl Default for EngineConfig {
    fn default() -> Self {
        EngineConfig {
            lamp_tolerance: 0.02,
            lamp_recover: 0.01,
            suspend_poll: Duration::from_millis(500),
            max_suspend: Duration::from_secs(3600),
            saturation_retries: 1,
            comms_retries: 5,
            event_timeout: Duration::from_secs(10),
            call_timeout: Duration::from_secs(120),
            operator: None,
            resume: ResumePolicy::Auto,
            storage_retry_max: Duration::from_secs(30),
            clock_factor: 1.0,
            instrument: None,
        }
    }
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

/// What a scan's submission stores besides the plan.
#[derive(Clone, Debug, Default)]
pub struct Submission {
    pub material: String,
    pub operator: Option<String>,
    pub config_hash: Option<String>,
    /// Simulator seed or similar key, recorded with the scan.
    pub seed: Option<i64>,
    /// The instrument that will measure it (`[device] instrument`).
    pub instrument: Option<String>,
}

/// The instrument model and plan a scan was submitted with (kept in the scan's plan JSON so
/// a resumed run lays out exactly the same segments).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct StoredPlan {
    plan: ScanPlan,
    instrument: InstrumentModel,
    /// The plan's (incident, hemisphere) blocks, so the store can export the scan without
    /// knowing what a plan is (`store::pabopto_io::blocks_of`).
    #[serde(default)]
    blocks: Vec<Block>,
}

/// Validates `plan` against `instrument` and queues it. Nothing moves.
pub async fn submit(
    store: &Store,
    plan: &ScanPlan,
    instrument: &InstrumentModel,
    sub: &Submission,
) -> Result<i64, EngineError> {
    let report = check(plan, DurationModel::new(instrument, 1.0), "");
    if !report.violations.is_empty() {
        return Err(EngineError::Invalid(report.violations));
    }
    let stored = StoredPlan {
        plan: plan.clone(),
        instrument: instrument.clone(),
        blocks: plan
            .blocks()
            .into_iter()
            .map(|(incident, hemisphere)| Block {
                incident,
                hemisphere,
            })
            .collect(),
    };
    let id = store
        .create_scan(&NewScan {
            material: sub.material.clone(),
            source: ScanSource::Device,
            plan_json: serde_json::to_string(&stored).unwrap_or_default(),
            state: RunState::Queued.as_str().into(),
            total_samples: report.points,
            config_hash: sub.config_hash.clone(),
            operator: sub.operator.clone(),
            seed: sub.seed,
            instrument: sub.instrument.clone(),
        })
        .await?;
    Ok(id)
}

/// The plan a device scan was submitted with. Imported scans hold a bare plan.
pub fn scan_plan(rec: &ScanRecord) -> Result<(ScanPlan, Option<InstrumentModel>), EngineError> {
    if let Ok(s) = serde_json::from_str::<StoredPlan>(&rec.plan_json) {
        return Ok((s.plan, Some(s.instrument)));
    }
    ScanPlan::parse(&rec.plan_json, PlanFormat::Json, "stored plan")
        .map(|p| (p, None))
        .map_err(|e| EngineError::BadPlan {
            scan: rec.id,
            message: e.to_string(),
        })
}

/// Puts an aborted or failed scan back in the queue; the engine runs it as a new run that
/// skips every committed segment.
pub async fn continue_scan(store: &Store, scan: i64) -> Result<(), EngineError> {
    let rec = store.scan(scan).await?;
    let state = RunState::parse(&rec.state);
    if !state.is_some_and(RunState::continuable) {
        return Err(EngineError::NotContinuable {
            scan,
            state: rec.state,
        });
    }
    store
        .set_scan_state(scan, RunState::Queued.as_str(), Some("continued"))
        .await?;
    Ok(())
}

/// The way out of a stuck state: moves a scan that is not over (queued, running, pausing,
/// paused, suspended, stopping) to where [`RunState::force`] lands, with the reason recorded.
/// An engine working on the scan (in this or another process) stops at its next checkpoint.
pub async fn force_stop(store: &Store, scan: i64, reason: &str) -> Result<RunState, EngineError> {
    let rec = store.scan(scan).await?;
    let state = RunState::parse(&rec.state).unwrap_or(RunState::Failed);
    if state.is_final() {
        return Err(EngineError::Run(format!(
            "scan {scan} is already {state}; nothing to stop"
        )));
    }
    let to = state.force();
    store
        .begin_interruption(scan, None, "forced", None, reason)
        .await?;
    store
        .set_scan_state(scan, to.as_str(), Some(reason))
        .await?;
    Ok(to)
}

/// A handle on a spawned engine.
pub struct EngineHandle {
    commands: mpsc::Sender<RunCommand>,
    progress: watch::Receiver<Option<Progress>>,
    degraded: watch::Receiver<Option<String>>,
    stopping: Arc<AtomicBool>,
    task: tokio::task::JoinHandle<Result<(), EngineError>>,
}

impl EngineHandle {
    /// Sends a command (fails only if the engine has ended).
    pub async fn send(&self, c: RunCommand) -> Result<(), EngineError> {
        if c == RunCommand::Shutdown {
            self.stopping.store(true, Ordering::SeqCst);
        }
        self.commands
            .send(c)
            .await
            .map_err(|_| EngineError::Run("the engine has stopped".into()))
    }
    /// Progress of the running scan, updated at every segment.
    pub fn progress(&self) -> watch::Receiver<Option<Progress>> {
        self.progress.clone()
    }
    /// Why the engine cannot do its work right now (the database refuses writes), if so.
    pub fn degraded(&self) -> watch::Receiver<Option<String>> {
        self.degraded.clone()
    }
    /// Asks the engine to leave at once (the running scan keeps its committed segments) and
    /// waits for it.
    pub async fn shutdown(self) -> Result<(), EngineError> {
        let _ = self.send(RunCommand::Shutdown).await;
        self.join().await
    }
    /// True once the engine's task has ended.
    pub fn is_finished(&self) -> bool {
        self.task.is_finished()
    }
    /// Waits for the engine to end.
    pub async fn join(self) -> Result<(), EngineError> {
        self.task
            .await
            .map_err(|e| EngineError::Run(format!("engine task panicked: {e}")))?
    }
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
}

/// Why a scan stopped running.
enum Stop {
    Paused,
    Shutdown,
    Aborted(String),
    Failed(String),
    /// The database refused a write for a reason that can pass.
    Storage(StoreError),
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

/// A storage error in words for the operator: the cause first.
fn storage_cause(e: &StoreError) -> String {
    if e.is_disk_full() {
        format!("disk full: {e}")
    } else {
        e.to_string()
    }
}

/// A suspender that tripped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Suspender {
    LampDrift,
    Saturation,
    Comms,
}

impl Suspender {
    fn kind(self) -> &'static str {
        match self {
            Suspender::LampDrift => "lamp_drift",
            Suspender::Saturation => "saturation",
            Suspender::Comms => "comms",
        }
    }
}

/// Per-run context.
struct Ctx {
    scan: i64,
    run: i64,
    plan: ScanPlan,
    model: InstrumentModel,
    cal: Calibration,
    plan_key: u64,
    total: u64,
    done: u64,
    run_started: Instant,
    /// The plan's segments, the ones committed, and the peak patches placed so far (by
    /// block): what the remaining-time model walks.
    layouts: Vec<BlockLayout>,
    committed: HashSet<u32>,
    patches: HashMap<u32, Vec<Segment>>,
    /// Where the head is after the last committed segment.
    at: AxisPositions,
    /// Device seconds per wall second.
    clock_factor: f64,
    /// Model time left when this run started, and now (wall seconds).
    remaining_at_start_s: f64,
    remaining_model_s: f64,
    paused_requested: bool,
    /// What the engine last set the shutter to.
    shutter_open: bool,
}

impl Ctx {
    /// Re-costs what is left with the duration model: actual patches where placed.
    fn refresh_remaining(&mut self) {
        self.remaining_model_s = DurationModel::new(&self.model, self.clock_factor)
            .remaining(
                &self.plan,
                &self.layouts,
                self.at,
                &self.committed,
                &self.patches,
            )
            .wall_s;
    }
}

/// One log line per scan state change.
fn log_state(scan: i64, s: RunState, why: Option<&str>) {
    let why = why.unwrap_or("");
    match s {
        RunState::Failed | RunState::Aborted | RunState::Suspended => {
            tracing::warn!(scan, state = %s, reason = why, "scan {s}")
        }
        _ => tracing::info!(scan, state = %s, reason = why, "scan {s}"),
    }
}

/// FNV-1a, for a stable per-plan key the simulator can derive samples from.
use crate::rng::fnv1a as fnv;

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
        }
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

    /// Recovers scans a dead process left behind, then works through the queue.
    pub async fn run(mut self, mode: Mode) -> Result<(), EngineError> {
        // Whatever a previous process left open, the light stays off until a segment runs.
        self.close_shutter().await;
        self.recover().await?;
        loop {
            self.drain_idle_commands().await?;
            if self.shutdown {
                return Ok(());
            }
            let mine = self.cfg.instrument.clone();
            let next = self
                .durable("reading the queue", |st| {
                    let mine = mine.clone();
                    async move {
                        st.scans_in_states_of(&[RunState::Queued.as_str()], mine.as_deref())
                            .await
                    }
                })
                .await?
                .into_iter()
                .next();
            match next {
                Some(_) if mode == Mode::Forever && !self.device_answers().await => {
                    // The instrument is not answering (it is being reconnected): the scan
                    // waits in the queue instead of failing at its first move.
                    match tokio::time::timeout(Duration::from_millis(500), self.commands.recv())
                        .await
                    {
                        Ok(Some(c)) => self.idle_command(c).await?,
                        Ok(None) => return Ok(()),
                        Err(_) => {}
                    }
                }
                Some(rec) => {
                    let reason = if rec.done_samples > 0 {
                        "continue"
                    } else {
                        "start"
                    };
                    self.run_scan(rec, reason).await?;
                }
                None if mode == Mode::UntilIdle => return Ok(()),
                None => {
                    match tokio::time::timeout(Duration::from_millis(500), self.commands.recv())
                        .await
                    {
                        Ok(Some(c)) => self.idle_command(c).await?,
                        Ok(None) => return Ok(()),
                        Err(_) => {}
                    }
                }
            }
        }
    }

    /// Deals with every scan a previous process left running: resumes it, or leaves it
    /// paused for the operator ([`ResumePolicy`]); finishes `stopping` ones as aborted.
    async fn recover(&mut self) -> Result<(), EngineError> {
        let left: Vec<&str> = RunState::ALL
            .iter()
            .filter(|s| s.resumable_after_crash())
            .map(|s| s.as_str())
            .collect();
        let mine = self.cfg.instrument.clone();
        let scans = self
            .durable("reading unfinished scans", |st| {
                let (left, mine) = (left.clone(), mine.clone());
                async move { st.scans_in_states_of(&left, mine.as_deref()).await }
            })
            .await?;
        for rec in scans {
            if rec.state == RunState::Stopping.as_str() {
                let why = rec
                    .state_reason
                    .clone()
                    .unwrap_or_else(|| "stopping when the process ended".into());
                self.record_state(rec.id, RunState::Aborted, Some(&why))
                    .await?;
                continue;
            }
            let id = rec.id;
            self.durable("recording the restart", |st| async move {
                st.begin_interruption(
                    id,
                    None,
                    "restart",
                    None,
                    "process ended while the scan was running",
                )
                .await
            })
            .await?;
            if self.cfg.resume == ResumePolicy::Ask {
                let why = format!(
                    "{AWAITING_OPERATOR}: the process ended while the scan was running; \
                     resume to continue from the last checkpoint"
                );
                self.record_state(rec.id, RunState::Paused, Some(&why))
                    .await?;
                continue;
            }
            // A device still being reconnected is waited for, not failed at the first move.
            let waiting = Instant::now();
            while !self.device_answers().await
                && !self.stopping.load(Ordering::SeqCst)
                && waiting.elapsed() < self.cfg.max_suspend
            {
                tokio::time::sleep(Duration::from_millis(500)).await;
            }
            tracing::info!(
                scan = rec.id,
                "resuming a scan the previous process left running"
            );
            self.run_scan(rec, "resume after restart").await?;
            if self.shutdown {
                break;
            }
        }
        Ok(())
    }

    /// Whether the device answers a status query now.
    async fn device_answers(&self) -> bool {
        self.bounded("STATUS", self.dev.status()).await.is_ok()
    }

    async fn drain_idle_commands(&mut self) -> Result<(), EngineError> {
        while let Ok(c) = self.commands.try_recv() {
            self.idle_command(c).await?;
        }
        Ok(())
    }

    /// A command that arrives while no scan is running.
    async fn idle_command(&mut self, c: RunCommand) -> Result<(), EngineError> {
        match c {
            RunCommand::Shutdown => self.shutdown = true,
            RunCommand::Abort { scan, reason } => {
                let rec = self.store.scan(scan).await?;
                if let Some(s) = RunState::parse(&rec.state) {
                    if s.can_go(RunState::Aborted) {
                        self.record_state(scan, RunState::Aborted, Some(&reason))
                            .await?;
                    }
                }
            }
            RunCommand::Resume(scan) => {
                // A scan a previous process (or a shutdown) left paused goes back to the queue.
                let rec = self.store.scan(scan).await?;
                if rec.state == RunState::Paused.as_str() {
                    self.record_state(scan, RunState::Queued, Some("resumed"))
                        .await?;
                }
            }
            RunCommand::Pause(_) => {}
        }
        Ok(())
    }

    async fn set_state(&self, ctx: &Ctx, s: RunState, why: Option<&str>) -> Result<(), Stop> {
        self.store.set_scan_state(ctx.scan, s.as_str(), why).await?;
        log_state(ctx.scan, s, why);
        self.publish(ctx, s);
        Ok(())
    }

    /// Writes a scan's state (retrying while the database refuses) and logs the change.
    async fn record_state(
        &self,
        scan: i64,
        s: RunState,
        why: Option<&str>,
    ) -> Result<(), EngineError> {
        self.durable("recording a scan's state", |st| async move {
            st.set_scan_state(scan, s.as_str(), why).await
        })
        .await?;
        log_state(scan, s, why);
        Ok(())
    }

    /// Runs a store call until it succeeds, waiting with backoff while the error is one that
    /// can pass (and reporting the engine degraded meanwhile). Gives up when shutdown is
    /// asked for: the database then still holds the last state it took, which the next start
    /// recovers from.
    async fn durable<T, F, Fut>(&self, what: &str, f: F) -> Result<T, StoreError>
    where
        F: Fn(Store) -> Fut,
        Fut: std::future::Future<Output = Result<T, StoreError>>,
    {
        let mut delay = Duration::from_millis(250);
        let mut failing_since: Option<Instant> = None;
        loop {
            match f(self.store.clone()).await {
                Ok(v) => {
                    if let Some(t) = failing_since {
                        self.degraded.send_replace(None);
                        tracing::info!(
                            lasted_s = t.elapsed().as_secs_f64(),
                            "database writable again ({what})"
                        );
                    }
                    return Ok(v);
                }
                Err(e) if e.is_transient() && !self.stopping.load(Ordering::SeqCst) => {
                    let cause = storage_cause(&e);
                    if failing_since.is_none() {
                        tracing::error!(cause = %cause, "storage error while {what}; retrying");
                        failing_since = Some(Instant::now());
                    }
                    self.degraded
                        .send_replace(Some(format!("storage: {cause}")));
                    tokio::time::sleep(delay).await;
                    delay = (delay * 2).min(self.cfg.storage_retry_max);
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// Closes the shutter, if the device answers (best effort: the light must not stay on,
    /// but a device that cannot be reached has nothing to close).
    async fn close_shutter(&self) {
        if let Err(e) = self.bounded("SHUTTER", self.dev.set_shutter(false)).await {
            tracing::debug!(error = %e, "closing the shutter failed");
        }
    }

    /// Publishes progress. The ETA is the duration model's wall time left (with the actual
    /// peak patches once the coarse passes have placed them), at the pace this run has kept
    /// against the model so far ([`duration::live_eta_s`]). Before any segment is done it is
    /// the model's figure itself, the one `plan check` and the queued scan's view give.
    fn publish(&self, ctx: &Ctx, state: RunState) {
        let eta_s = duration::live_eta_s(
            ctx.remaining_model_s,
            ctx.remaining_at_start_s - ctx.remaining_model_s,
            ctx.run_started.elapsed().as_secs_f64(),
        );
        self.progress.send_replace(Some(Progress {
            scan: ctx.scan,
            state,
            done: ctx.done,
            total: ctx.total,
            eta_s,
            reason: None,
        }));
    }

    /// Runs one scan to its end (done, aborted, failed), or returns with it paused.
    async fn run_scan(&mut self, rec: ScanRecord, reason: &str) -> Result<(), EngineError> {
        let scan = rec.id;
        let identity = serde_json::to_string(&self.dev.identity()).unwrap_or_default();
        let operator = self.cfg.operator.clone();
        let run = self
            .durable("starting a run", |st| {
                let (identity, operator) = (identity.clone(), operator.clone());
                async move {
                    st.start_run_by(scan, reason, Some(&identity), operator.as_deref())
                        .await
                }
            })
            .await?;
        // The scan runs again: whatever held it (pause, restart, shutdown) is over.
        self.durable("ending open interruptions", |st| async move {
            st.end_open_interruptions(scan).await
        })
        .await?;
        tracing::info!(scan, run, reason, material = %rec.material, "scan started");
        let mut rec = rec;
        let outcome = loop {
            match self.prepare_and_measure(&rec, run).await {
                Err(Stop::Storage(e)) => match self.storage_outage(scan, run, &e).await {
                    Ok(()) => {
                        rec =
                            self.durable("reading the scan back", |st| async move {
                                st.scan(scan).await
                            })
                            .await?;
                    }
                    Err(stop) => break Err(stop),
                },
                other => break other,
            }
        };
        // No segment is measured until the next one starts.
        self.close_shutter().await;
        let (end, why) = match outcome {
            Ok(()) => (RunState::Done, None),
            Err(Stop::Paused) => (RunState::Paused, Some("paused by operator".to_string())),
            Err(Stop::Shutdown) => match self.cfg.resume {
                ResumePolicy::Ask => (
                    RunState::Paused,
                    Some(format!(
                        "{AWAITING_OPERATOR}: the daemon stopped during the scan; \
                         resume to continue from the last checkpoint"
                    )),
                ),
                ResumePolicy::Auto => (
                    RunState::Queued,
                    Some("engine shut down; resumes at the next start".to_string()),
                ),
            },
            Err(Stop::Aborted(why)) => (RunState::Aborted, Some(why)),
            Err(Stop::Failed(why)) => (RunState::Failed, Some(why)),
            Err(Stop::Storage(e)) => (RunState::Failed, Some(format!("store: {e}"))),
        };
        if end != RunState::Done {
            let (kind, msg) = (end.as_str(), why.clone().unwrap_or_default());
            self.durable("recording the interruption", |st| {
                let msg = msg.clone();
                async move {
                    st.begin_interruption(scan, Some(run), kind, None, &msg)
                        .await
                }
            })
            .await?;
        }
        self.record_state(scan, end, why.as_deref()).await?;
        self.durable("ending the run", |st| {
            let why = why.clone();
            async move { st.end_run(run, end.as_str(), why.as_deref()).await }
        })
        .await?;
        // Clone first: the watch's read guard must be gone before sending (edition 2021 keeps
        // temporaries of an `if let` scrutinee alive for the whole block).
        let last = self.progress.borrow().clone();
        if let Some(mut p) = last {
            p.state = end;
            self.progress.send_replace(Some(p));
        }
        Ok(())
    }

    /// While the database refuses writes: the device stops, the shutter closes, the engine
    /// reports itself degraded and the live progress says suspended with the cause; every
    /// backoff step tries to record the outage, and the first write that succeeds ends it.
    /// `Ok` means the scan continues from its last committed segment; an abort or a pause
    /// asked for meanwhile, or a shutdown, is returned as the stop it is.
    async fn storage_outage(
        &mut self,
        scan: i64,
        run: i64,
        first: &StoreError,
    ) -> Result<(), Stop> {
        let began = Instant::now();
        let mut cause = storage_cause(first);
        tracing::error!(scan, cause = %cause, "storage error: scan suspended until the database takes writes again");
        let _ = self.bounded("STOP", self.dev.stop()).await;
        self.close_shutter().await;
        let mut delay = Duration::from_millis(500);
        let mut abort: Option<String> = None;
        let mut pause = false;
        loop {
            self.degraded
                .send_replace(Some(format!("storage: {cause}")));
            let why = format!("suspended: storage error: {cause}");
            self.progress.send_modify(|p| {
                if let Some(p) = p.as_mut().filter(|p| p.scan == scan) {
                    p.state = RunState::Suspended;
                    p.reason = Some(why.clone());
                }
            });
            tokio::select! {
                _ = tokio::time::sleep(delay) => {}
                c = self.commands.recv() => {
                    match c {
                        Some(RunCommand::Shutdown) | None => {
                            self.shutdown = true;
                            return Err(Stop::Shutdown);
                        }
                        Some(RunCommand::Abort { scan: s, reason }) if s == scan => abort = Some(reason),
                        Some(RunCommand::Pause(s)) if s == scan => pause = true,
                        Some(RunCommand::Resume(s)) if s == scan => pause = false,
                        Some(_) => {}
                    }
                    continue;
                }
            }
            delay = (delay * 2).min(self.cfg.storage_retry_max);
            let lasted = began.elapsed().as_secs_f64();
            let msg = format!("storage error: {cause}");
            match self
                .store
                .record_past_interruption(scan, Some(run), "storage", None, &msg, lasted)
                .await
            {
                Ok(_) => break,
                Err(e) if e.is_transient() => cause = storage_cause(&e),
                Err(e) => return Err(Stop::Failed(format!("store: {e}"))),
            }
        }
        self.degraded.send_replace(None);
        tracing::info!(
            scan,
            lasted_s = began.elapsed().as_secs_f64(),
            "database takes writes again; the scan continues from its last checkpoint"
        );
        if let Some(r) = abort {
            return Err(Stop::Aborted(r));
        }
        if pause {
            return Err(Stop::Paused);
        }
        Ok(())
    }

    async fn bounded<T>(
        &self,
        what: &str,
        f: impl std::future::Future<Output = Result<T, DeviceError>>,
    ) -> Result<T, DeviceError> {
        match tokio::time::timeout(self.cfg.call_timeout, f).await {
            Ok(r) => r,
            Err(_) => Err(DeviceError::Timeout {
                verb: what.to_string(),
                timeout_ms: self.cfg.call_timeout.as_millis() as u64,
                attempts: 1,
            }),
        }
    }

    /// Homes, calibrates (or reuses the scan's calibration) and measures what is not stored.
    async fn prepare_and_measure(&mut self, rec: &ScanRecord, run: i64) -> Result<(), Stop> {
        let (plan, stored_model) = scan_plan(rec).map_err(|e| Stop::Failed(e.to_string()))?;
        let device_model = self.instrument();
        let model = match stored_model {
            // A scan not measured yet is laid out on the device it runs on: it may have been
            // submitted while the instrument was unreachable, against the nominal model.
            Some(m) if rec.done_samples == 0 && m != device_model => {
                let stored = StoredPlan {
                    plan: plan.clone(),
                    instrument: device_model.clone(),
                    blocks: plan
                        .blocks()
                        .into_iter()
                        .map(|(incident, hemisphere)| Block {
                            incident,
                            hemisphere,
                        })
                        .collect(),
                };
                let total: u64 = path::layout(&plan, &device_model)
                    .iter()
                    .map(|b| b.points())
                    .sum();
                let json = serde_json::to_string(&stored).unwrap_or_default();
                self.store.set_scan_plan(rec.id, &json, total).await?;
                tracing::info!(
                    scan = rec.id,
                    total,
                    "scan laid out again on the device's own model"
                );
                device_model
            }
            Some(m) => m,
            None => device_model,
        };
        self.store
            .set_scan_state(rec.id, RunState::Running.as_str(), None)
            .await?;
        let dev = self.dev.clone();
        self.home(&dev)
            .await
            .map_err(|e| Stop::Failed(format!("homing failed: {e}")))?;
        let cal = match rec
            .calibration_json
            .as_deref()
            .and_then(|j| serde_json::from_str::<Calibration>(j).ok())
        {
            Some(c) => c,
            None => {
                let c = self
                    .calibrate(&plan, &model)
                    .await
                    .map_err(|e| Stop::Failed(format!("calibration failed: {e}")))?;
                let id = self.dev.identity();
                self.store
                    .set_scan_device(
                        rec.id,
                        &serde_json::to_string(&id).unwrap_or_default(),
                        &id.firmware,
                        &serde_json::to_string(&c).unwrap_or_default(),
                    )
                    .await?;
                c
            }
        };
        self.apply_settings(&plan)
            .await
            .map_err(|e| Stop::Failed(format!("setting up the detector: {e}")))?;

        let layouts = path::layout(&plan, &model);
        let committed: HashSet<u32> = self
            .store
            .committed_segments(rec.id)
            .await?
            .into_iter()
            .collect();
        let total: u64 = layouts.iter().map(|b| b.points()).sum();
        let mut ctx = Ctx {
            scan: rec.id,
            run,
            plan_key: fnv(serde_json::to_string(&plan).unwrap_or_default().as_bytes()),
            plan,
            cal,
            // A scan never measured may just have been laid out again (above).
            total: if rec.done_samples == 0 {
                total
            } else {
                rec.total_samples.max(total)
            },
            done: rec.done_samples,
            run_started: Instant::now(),
            layouts: layouts.clone(),
            committed: committed.clone(),
            patches: HashMap::new(),
            at: home_position(),
            clock_factor: self.cfg.clock_factor,
            remaining_at_start_s: 0.0,
            remaining_model_s: 0.0,
            paused_requested: false,
            shutter_open: true,
            model,
        };
        ctx.refresh_remaining();
        ctx.remaining_at_start_s = ctx.remaining_model_s;
        self.publish(&ctx, RunState::Running);
        for b in &layouts {
            for seg in &b.coarse {
                if !committed.contains(&seg.index) {
                    self.segment(&mut ctx, seg).await?;
                }
            }
            if b.peak_rows > 0 {
                let rows_left =
                    (0..b.peak_rows).any(|r| !committed.contains(&(b.first_peak_index + r)));
                if rows_left {
                    let rows = self.peak_rows(&ctx, b).await?;
                    // The patch is placed: cost it where it is from now on.
                    let before = ctx.remaining_model_s;
                    ctx.patches.insert(b.block, rows.clone());
                    ctx.refresh_remaining();
                    // Re-costing is not work done: keep the pace measurement continuous.
                    ctx.remaining_at_start_s += ctx.remaining_model_s - before;
                    self.publish(&ctx, RunState::Running);
                    for seg in &rows {
                        if !committed.contains(&seg.index) {
                            self.segment(&mut ctx, seg).await?;
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// The dense patch of a block, centred on the peak of its stored coarse samples.
    async fn peak_rows(&self, ctx: &Ctx, b: &BlockLayout) -> Result<Vec<Segment>, Stop> {
        let Some(peak) = ctx.plan.peak else {
            return Ok(Vec::new());
        };
        let coarse: Vec<StoredSample> = self
            .store
            .segments(ctx.scan, Some(b.block))
            .await?
            .into_iter()
            .filter(|s| s.pass == Pass::Coarse.as_str())
            .flat_map(|s| s.samples)
            .collect();
        let side = path::detector_side(b.incident, b.hemisphere);
        let in_hemisphere: Vec<StoredSample> = coarse
            .into_iter()
            .filter(|s| s.outgoing.dir().side() == side)
            .collect();
        let centre =
            find_peak(&in_hemisphere, 1.5 * ctx.plan.path_spacing_deg).unwrap_or_else(|| {
                match b.hemisphere {
                    Hemisphere::Reflection => b.incident.dir().mirrored(),
                    Hemisphere::Transmission => b.incident.dir().reversed(),
                }
            });
        Ok(path::peak_rows(b, centre, peak.step_deg, &ctx.model))
    }

    /// Homes, first stopping whatever the previous scan (or a dead process) left moving: a
    /// device still finishing an aborted sweep answers `busy` for a moment.
    async fn home(&self, dev: &Arc<dyn Goniometer>) -> Result<(), DeviceError> {
        let _ = self.bounded("STOP", dev.stop()).await;
        let mut attempt = 0;
        loop {
            match self.bounded("HOME", dev.home()).await {
                Err(e)
                    if e.code() == Some(crate::device::goniometer::ErrorCode::Busy)
                        && attempt < 10 =>
                {
                    attempt += 1;
                    let _ = self.bounded("STOP", dev.stop()).await;
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
                r => return r,
            }
        }
    }

    /// Dark readings per range with the shutter closed, then the lamp reference.
    async fn calibrate(
        &self,
        plan: &ScanPlan,
        model: &InstrumentModel,
    ) -> Result<Calibration, EngineError> {
        let dev = self.dev.clone();
        let det = dev.detector_info();
        self.bounded("INTEG", dev.set_integration(plan.detector.integration_ms))
            .await?;
        self.bounded("SHUTTER", dev.set_shutter(false)).await?;
        let mut dark = Vec::with_capacity(det.gains.len());
        for r in 0..det.gains.len().min(model.ranges.max(1) as usize) {
            self.bounded("RANGE", dev.set_range(RangeMode::Fixed(r as u8)))
                .await?;
            let reading = self.bounded("READ", dev.read()).await?;
            dark.push(reading.counts);
        }
        self.bounded("SHUTTER", dev.set_shutter(true)).await?;
        let lamp = self.bounded("LAMP", dev.lamp()).await?;
        Ok(Calibration::new(&det, dark, lamp.current_a)?)
    }

    /// Handles commands that arrive while a segment runs. Returns a stop for an abort.
    async fn on_command(&mut self, ctx: &mut Ctx, c: RunCommand) -> Result<(), Stop> {
        match c {
            RunCommand::Pause(s) if s == ctx.scan => {
                if !ctx.paused_requested {
                    ctx.paused_requested = true;
                    self.set_state(ctx, RunState::Pausing, Some("pause requested"))
                        .await?;
                }
                Ok(())
            }
            RunCommand::Abort { scan, reason } if scan == ctx.scan => {
                self.set_state(ctx, RunState::Stopping, Some(&reason))
                    .await?;
                let _ = self.bounded("STOP", self.dev.stop()).await;
                Err(Stop::Aborted(reason))
            }
            RunCommand::Abort { scan, reason } => {
                // A queued scan can be taken out of the queue while another one runs.
                if let Ok(rec) = self.store.scan(scan).await {
                    if RunState::parse(&rec.state).is_some_and(|s| s.can_go(RunState::Aborted)) {
                        self.store
                            .set_scan_state(scan, RunState::Aborted.as_str(), Some(&reason))
                            .await?;
                    }
                }
                Ok(())
            }
            RunCommand::Shutdown => {
                // Leave now: the unfinished segment is dropped (measured again on resume),
                // every committed one is kept.
                self.shutdown = true;
                let _ = self.bounded("STOP", self.dev.stop()).await;
                Err(Stop::Shutdown)
            }
            _ => Ok(()),
        }
    }

    /// Measures and commits one segment, suspending and retrying as the suspenders demand.
    async fn segment(&mut self, ctx: &mut Ctx, seg: &Segment) -> Result<(), Stop> {
        let mut saturated_tries = 0u32;
        let mut comms_tries = 0u32;
        loop {
            // Lamp drift suspender: check the monitor before committing time to a sweep.
            match self.bounded("LAMP", self.dev.lamp()).await {
                Ok(l) => {
                    let dev = (l.current_a / ctx.cal.lamp_ref_a - 1.0).abs();
                    if dev > self.cfg.lamp_tolerance {
                        let msg = format!(
                            "lamp monitor {:.4e} A is {:.1}% from the reference {:.4e} A",
                            l.current_a,
                            100.0 * dev,
                            ctx.cal.lamp_ref_a
                        );
                        self.suspend(ctx, seg, Suspender::LampDrift, &msg).await?;
                        continue;
                    }
                }
                Err(e) => {
                    comms_tries += 1;
                    self.comms_problem(ctx, seg, &e, comms_tries).await?;
                    continue;
                }
            }
            if !ctx.shutter_open {
                if let Err(e) = self.bounded("SHUTTER", self.dev.set_shutter(true)).await {
                    comms_tries += 1;
                    self.comms_problem(ctx, seg, &e, comms_tries).await?;
                    continue;
                }
                ctx.shutter_open = true;
            }
            match self.sweep(ctx, seg).await? {
                SweepResult::Complete { samples, lamp_end } => {
                    let sat = samples.iter().any(|s| s.flags & FLAG_SATURATED != 0);
                    if sat && saturated_tries < self.cfg.saturation_retries {
                        saturated_tries += 1;
                        let n = samples
                            .iter()
                            .filter(|s| s.flags & FLAG_SATURATED != 0)
                            .count();
                        let msg = format!("{n} saturated samples in segment {}", seg.index);
                        self.suspend(ctx, seg, Suspender::Saturation, &msg).await?;
                        continue;
                    }
                    let drift = (lamp_end / ctx.cal.lamp_ref_a - 1.0).abs();
                    if lamp_end.is_finite() && drift > self.cfg.lamp_tolerance {
                        let msg = format!(
                            "lamp monitor drifted {:.1}% during segment {}",
                            100.0 * drift,
                            seg.index
                        );
                        self.suspend(ctx, seg, Suspender::LampDrift, &msg).await?;
                        continue;
                    }
                    self.commit(ctx, seg, &samples, lamp_end).await?;
                    if self.shutdown {
                        // Leave cleanly at a checkpoint; the next start resumes here.
                        return Err(Stop::Shutdown);
                    }
                    if ctx.paused_requested {
                        ctx.paused_requested = false;
                        self.close_shutter().await;
                        ctx.shutter_open = false;
                        self.set_state(ctx, RunState::Paused, Some("paused by operator"))
                            .await?;
                        self.paused(ctx).await?;
                    }
                    return Ok(());
                }
                SweepResult::Incomplete(e) => {
                    comms_tries += 1;
                    self.comms_problem(ctx, seg, &e, comms_tries).await?;
                }
            }
        }
    }

    async fn comms_problem(
        &mut self,
        ctx: &mut Ctx,
        seg: &Segment,
        e: &DeviceError,
        tries: u32,
    ) -> Result<(), Stop> {
        match e {
            // The device refused the request itself (soft limit, not homed, ...): retrying
            // the same request cannot help.
            DeviceError::Device { .. } => Err(Stop::Failed(format!("segment {}: {e}", seg.index))),
            _ if tries > self.cfg.comms_retries => Err(Stop::Failed(format!(
                "segment {}: {e} (after {} attempts)",
                seg.index, tries
            ))),
            _ => {
                // Suspended at once, so the interruption covers the whole outage; the first
                // recovery probe stops whatever sweep may be left running.
                let msg = format!("segment {}: {e}", seg.index);
                self.suspend(ctx, seg, Suspender::Comms, &msg).await
            }
        }
    }

    /// Waits in `paused` for resume or abort.
    async fn paused(&mut self, ctx: &mut Ctx) -> Result<(), Stop> {
        let int = self
            .store
            .begin_interruption(ctx.scan, Some(ctx.run), "pause", None, "paused by operator")
            .await?;
        loop {
            match self.commands.recv().await {
                Some(RunCommand::Resume(s)) if s == ctx.scan => break,
                Some(RunCommand::Abort { scan, reason }) if scan == ctx.scan => {
                    self.store.end_interruption(int).await?;
                    return Err(Stop::Aborted(reason));
                }
                Some(RunCommand::Shutdown) => {
                    self.shutdown = true;
                    self.store.end_interruption(int).await?;
                    return Err(Stop::Paused);
                }
                Some(c) => self.on_command(ctx, c).await?,
                None => return Err(Stop::Paused),
            }
        }
        self.store.end_interruption(int).await?;
        self.set_state(ctx, RunState::Running, None).await
    }

    /// Suspends the scan until `which` recovers (or the suspension times out or is aborted).
    async fn suspend(
        &mut self,
        ctx: &mut Ctx,
        seg: &Segment,
        which: Suspender,
        msg: &str,
    ) -> Result<(), Stop> {
        tracing::warn!(
            scan = ctx.scan,
            segment = seg.index,
            kind = which.kind(),
            "{msg}"
        );
        self.close_shutter().await;
        ctx.shutter_open = false;
        self.set_state(ctx, RunState::Suspended, Some(msg)).await?;
        let int = self
            .store
            .begin_interruption(ctx.scan, Some(ctx.run), which.kind(), Some(seg.index), msg)
            .await?;
        let started = Instant::now();
        loop {
            let wait = tokio::time::sleep(self.cfg.suspend_poll);
            tokio::select! {
                _ = wait => {}
                c = self.commands.recv() => {
                    if let Some(c) = c {
                        if let Err(stop) = self.on_command(ctx, c).await {
                            self.store.end_interruption(int).await?;
                            return Err(stop);
                        }
                    }
                    continue;
                }
            }
            if self.recovered(ctx, seg, which).await {
                break;
            }
            if started.elapsed() > self.cfg.max_suspend {
                self.store.end_interruption(int).await?;
                return Err(Stop::Failed(format!(
                    "suspended for more than {:?} ({msg})",
                    self.cfg.max_suspend
                )));
            }
        }
        self.store.end_interruption(int).await?;
        let next = if ctx.paused_requested {
            RunState::Pausing
        } else {
            RunState::Running
        };
        self.set_state(ctx, next, None).await
    }

    /// One recovery probe.
    async fn recovered(&self, ctx: &Ctx, seg: &Segment, which: Suspender) -> bool {
        let dev = self.dev.clone();
        match which {
            Suspender::LampDrift => match self.bounded("LAMP", dev.lamp()).await {
                Ok(l) => (l.current_a / ctx.cal.lamp_ref_a - 1.0).abs() <= self.cfg.lamp_recover,
                Err(_) => false,
            },
            Suspender::Saturation => {
                let to = seg.start();
                if self.bounded("MOVE", dev.move_to(to)).await.is_err() {
                    return false;
                }
                // The probe needs the light; the shutter is closed again right after.
                if self
                    .bounded("SHUTTER", dev.set_shutter(true))
                    .await
                    .is_err()
                {
                    return false;
                }
                let reading = self.bounded("READ", dev.read()).await;
                self.close_shutter().await;
                matches!(reading, Ok(r) if r.status != SampleStatus::Saturated)
            }
            Suspender::Comms => {
                // Whatever was in flight is abandoned: the device must answer a STOP (and so
                // be reachable and idle) before anything else.
                if self.bounded("STOP", dev.stop()).await.is_err() {
                    return false;
                }
                let homed = match self.bounded("STATUS", dev.status()).await {
                    Ok(s) if s.homed => true,
                    Ok(_) => self.bounded("HOME", dev.home()).await.is_ok(),
                    Err(_) => false,
                };
                // A device that reset forgot its settings (shutter, range, integration).
                homed && self.apply_settings(&ctx.plan).await.is_ok()
            }
        }
    }

    /// Puts the detector settings of the plan on the device and opens the shutter.
    async fn apply_settings(&self, plan: &ScanPlan) -> Result<(), DeviceError> {
        let dev = self.dev.clone();
        let range = match plan.detector.range {
            RangeSetting::Auto => RangeMode::Auto,
            RangeSetting::Fixed(r) => RangeMode::Fixed(r),
        };
        self.bounded("INTEG", dev.set_integration(plan.detector.integration_ms))
            .await?;
        self.bounded("RANGE", dev.set_range(range)).await?;
        self.bounded("SHUTTER", dev.set_shutter(true)).await
    }

    /// One sweep of a segment; collects and calibrates its samples.
    async fn sweep(&mut self, ctx: &mut Ctx, seg: &Segment) -> Result<SweepResult, Stop> {
        let dev = self.dev.clone();
        let rate = seg.rate(&ctx.model);
        let start: AxisPositions = seg.start();
        if let Err(e) = self.bounded("MOVE", dev.move_to(start)).await {
            return Ok(SweepResult::Incomplete(e));
        }
        let sweep = SweepPath {
            plan: fnv(&[ctx.plan_key.to_le_bytes(), (seg.index as u64).to_le_bytes()].concat()),
            sample: seg.pose(),
            segments: vec![seg.sweep(rate)],
            rate_hz: rate,
        };
        let mut stream = match self.bounded("SWEEP", dev.sweep(sweep)).await {
            Ok(s) => s,
            Err(e) => return Ok(SweepResult::Incomplete(e)),
        };
        let mut got: Vec<Option<StoredSample>> = vec![None; seg.points as usize];
        loop {
            let ev = tokio::select! {
                ev = tokio::time::timeout(self.cfg.event_timeout, stream.next()) => ev,
                c = self.commands.recv() => {
                    if let Some(c) = c {
                        self.on_command(ctx, c).await?;
                    }
                    continue;
                }
            };
            let ev = match ev {
                Err(_) => {
                    // No STOP here: over a dead link it would only delay the suspension; the
                    // communication suspender's first probe sends it.
                    return Ok(SweepResult::Incomplete(DeviceError::Timeout {
                        verb: "SWEEP".into(),
                        timeout_ms: self.cfg.event_timeout.as_millis() as u64,
                        attempts: 1,
                    }));
                }
                Ok(None) => return Ok(SweepResult::Incomplete(DeviceError::Closed)),
                Ok(Some(Err(e))) => return Ok(SweepResult::Incomplete(e)),
                Ok(Some(Ok(ev))) => ev,
            };
            match ev {
                SweepEvent::Sample(s) => {
                    let Some(slot) = got.get_mut(s.index as usize) else {
                        continue; // beyond the planned count: not part of this segment
                    };
                    let outgoing = s.outgoing;
                    let mut flags = 0u8;
                    match s.status {
                        SampleStatus::Ok => {}
                        SampleStatus::Saturated => flags |= FLAG_SATURATED,
                        SampleStatus::Blind => flags |= FLAG_BLIND,
                    }
                    let bsdf = ctx
                        .cal
                        .bsdf(s.signal, s.range, outgoing.dir())
                        .unwrap_or(f64::NAN);
                    *slot = Some(StoredSample {
                        seq: s.seq.min(u32::MAX as u64) as u32,
                        time_s: s.time_s,
                        outgoing,
                        raw: s.signal,
                        range: s.range,
                        bsdf,
                        flags,
                    });
                }
                SweepEvent::Gap {
                    segment,
                    first,
                    count,
                } => {
                    tracing::warn!(
                        scan = ctx.scan,
                        segment = seg.index,
                        sweep_segment = segment,
                        first,
                        count,
                        "gap in sweep"
                    );
                }
                SweepEvent::Interrupted { reason, .. } => {
                    let id = self
                        .store
                        .begin_interruption(
                            ctx.scan,
                            Some(ctx.run),
                            "device_reset",
                            Some(seg.index),
                            &reason,
                        )
                        .await;
                    if let Ok(id) = id {
                        // An event, not a period: the suspension that follows records the outage.
                        let _ = self.store.end_interruption(id).await;
                    }
                    // The samples after a reset were taken with the device's power-up
                    // settings: measure the whole segment again once it is set up.
                    let _ = self.bounded("STOP", dev.stop()).await;
                    return Ok(SweepResult::Incomplete(DeviceError::Transport(format!(
                        "device reset during segment {}: {reason}",
                        seg.index
                    ))));
                }
                SweepEvent::SegmentEnd { .. } => {}
                SweepEvent::End { lamp_end_a, .. } => {
                    let missing = got.iter().filter(|s| s.is_none()).count();
                    if missing > 0 {
                        return Ok(SweepResult::Incomplete(DeviceError::BadReply {
                            verb: "SWEEP".into(),
                            detail: format!(
                                "segment {}: {missing} of {} samples missing",
                                seg.index, seg.points
                            ),
                        }));
                    }
                    return Ok(SweepResult::Complete {
                        samples: got.into_iter().flatten().collect(),
                        lamp_end: lamp_end_a,
                    });
                }
            }
        }
    }

    async fn commit(
        &mut self,
        ctx: &mut Ctx,
        seg: &Segment,
        samples: &[StoredSample],
        lamp: f64,
    ) -> Result<(), Stop> {
        let row = SegmentRow {
            seg_index: seg.index,
            block: seg.block,
            pass: seg.pass.as_str(),
            incident: seg.incident,
            hemisphere: seg.hemisphere,
            det_theta: Some(seg.det_theta),
            det_phi_from: Some(seg.phi_from),
            det_phi_to: Some(seg.phi_to),
            points: seg.points,
            lamp_monitor: lamp.is_finite().then_some(lamp),
        };
        self.store
            .commit_segment(ctx.scan, Some(ctx.run), &row, samples)
            .await?;
        ctx.done += samples.len() as u64;
        ctx.committed.insert(seg.index);
        ctx.at = seg.end();
        ctx.refresh_remaining();
        // Another process (`goniod scan abort`) may have forced the scan out of its state:
        // honour it at this checkpoint.
        let now = self.store.scan(ctx.scan).await?;
        if now.state == RunState::Aborted.as_str() || now.state == RunState::Failed.as_str() {
            let _ = self.bounded("STOP", self.dev.stop()).await;
            return Err(Stop::Aborted(
                now.state_reason
                    .unwrap_or_else(|| "aborted from another process".into()),
            ));
        }
        let state = if ctx.paused_requested {
            RunState::Pausing
        } else {
            RunState::Running
        };
        self.publish(ctx, state);
        Ok(())
    }
}

enum SweepResult {
    Complete {
        samples: Vec<StoredSample>,
        lamp_end: f64,
    },
    Incomplete(DeviceError),
}
