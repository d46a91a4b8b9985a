//! Database writes through an outage: segments held in memory while the scan goes on, other
//! writes retried with backoff while the engine reports itself degraded, and the scan
//! suspended (device stopped) when the held segments reach their bound or a write cannot wait,
//! until the database takes writes again.

use super::{Engine, RunCommand, Stop};
use crate::acquisition::state::RunState;
use crate::backoff::Backoff;
use crate::store::codec::StoredSample;
use crate::store::instrument::LockState;
use crate::store::{SegmentRow, Store, StoreError};
use std::collections::VecDeque;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// A measured segment the database has not taken yet.
pub(super) struct HeldSegment {
    scan: i64,
    run: i64,
    row: SegmentRow,
    samples: Vec<StoredSample>,
}

impl HeldSegment {
    fn bytes(&self) -> usize {
        std::mem::size_of::<Self>() + self.samples.len() * std::mem::size_of::<StoredSample>()
    }
}

/// The segments held through an outage, oldest first, and why the database does not take
/// them.
#[derive(Default)]
pub(super) struct Held {
    segments: VecDeque<HeldSegment>,
    bytes: usize,
    since: Option<Instant>,
    cause: String,
}

impl Held {
    pub(super) fn is_empty(&self) -> bool {
        self.segments.is_empty()
    }

    fn samples(&self) -> usize {
        self.segments.iter().map(|h| h.samples.len()).sum()
    }

    /// "3 segments (4500 samples, 0.2 MiB)".
    fn describe(&self) -> String {
        format!(
            "{} segment{} ({} samples, {:.1} MiB)",
            self.segments.len(),
            if self.segments.len() == 1 { "" } else { "s" },
            self.samples(),
            self.bytes as f64 / (1u64 << 20) as f64
        )
    }
}

/// A storage error in words for the operator: the cause first.
pub(super) fn storage_cause(e: &StoreError) -> String {
    if e.is_disk_full() {
        format!("disk full: {e}")
    } else {
        e.to_string()
    }
}

impl Engine {
    /// Why the instrument's scans must not be written now (the instrument lock is not held),
    /// if so.
    pub(super) fn lock_problem(&self) -> Option<String> {
        let state = self.lock.as_ref()?.borrow().clone();
        state.problem(self.cfg.instrument.as_deref().unwrap_or("this instrument"))
    }

    /// Whether another daemon has the instrument now (this one must not measure).
    pub(super) fn instrument_taken(&self) -> bool {
        self.lock
            .as_ref()
            .is_some_and(|l| *l.borrow() == LockState::TakenByOther)
    }

    /// Why the database does not take the held segments.
    pub(super) fn held_cause(&self) -> &str {
        &self.held.cause
    }

    /// Keeps a segment the database did not take, after every one held before it, and reports
    /// the engine degraded with the cause. Past the bound it returns the outage that suspends
    /// the scan (the segment is kept).
    pub(super) fn hold(
        &mut self,
        scan: i64,
        run: i64,
        row: SegmentRow,
        samples: Vec<StoredSample>,
        cause: String,
    ) -> Result<(), Stop> {
        if self.held.is_empty() {
            self.held.since = Some(Instant::now());
            tracing::error!(scan, cause = %cause, "the database does not take segments: the scan goes on, its segments held in memory in order until it does");
        }
        let h = HeldSegment {
            scan,
            run,
            row,
            samples,
        };
        self.held.bytes += h.bytes();
        self.held.segments.push_back(h);
        self.held.cause = cause;
        let report = format!(
            "storage: {}; {} held in memory until the database takes them",
            self.held.cause,
            self.held.describe()
        );
        self.degraded.send_replace(Some(report.clone()));
        self.progress.send_modify(|p| {
            if let Some(p) = p.as_mut().filter(|p| p.scan == scan) {
                p.reason = Some(report.clone());
            }
        });
        if self.held.segments.len() >= self.cfg.outage_segments.max(1)
            || self.held.bytes >= self.cfg.outage_bytes
        {
            return Err(Stop::Outage {
                kind: "storage",
                cause: format!(
                    "{}; {} held in memory, the bound ([acquisition] outage_segments / outage_mib)",
                    self.held.cause,
                    self.held.describe()
                ),
            });
        }
        Ok(())
    }

    /// Commits the held segments, oldest first, each attempt bounded by
    /// [`super::EngineConfig::outage_probe`]. True when none is left (then the engine is no
    /// longer degraded); false when the database still refuses, with the cause kept. A
    /// segment the database reports as already stored was taken by an attempt whose answer
    /// was lost (the commit is one transaction): it counts as committed.
    pub(super) async fn flush_held(&mut self) -> Result<bool, StoreError> {
        if self.held.is_empty() {
            return Ok(true);
        }
        if let Some(why) = self.lock_problem() {
            self.held.cause = why;
            return Ok(false);
        }
        let n = self.held.segments.len();
        while let Some(h) = self.held.segments.front() {
            let attempt = tokio::time::timeout(
                self.cfg.outage_probe,
                self.store
                    .commit_segment(h.scan, Some(h.run), &h.row, &h.samples),
            )
            .await;
            match attempt {
                Ok(Ok(())) | Ok(Err(StoreError::DuplicateSegment { .. })) => {
                    let bytes = h.bytes();
                    self.held.segments.pop_front();
                    self.held.bytes -= bytes;
                }
                Ok(Err(e)) if e.is_transient() => {
                    self.held.cause = storage_cause(&e);
                    return Ok(false);
                }
                Ok(Err(e)) => return Err(e),
                Err(_) => {
                    self.held.cause = format!(
                        "the database did not answer within {:?}",
                        self.cfg.outage_probe
                    );
                    return Ok(false);
                }
            }
        }
        let lasted = self
            .held
            .since
            .take()
            .map_or(0.0, |t| t.elapsed().as_secs_f64());
        tracing::info!(
            segments = n,
            lasted_s = lasted,
            "the database takes writes again: the held segments are committed, in order"
        );
        self.held.bytes = 0;
        self.degraded.send_replace(None);
        Ok(true)
    }

    /// Drops whatever is held (a shutdown or an abort that cannot wait for the database): the
    /// segments are measured again when the scan resumes.
    pub(super) fn drop_held(&mut self, scan: i64) {
        if !self.held.is_empty() {
            tracing::warn!(
                scan,
                held = %self.held.describe(),
                "segments held through the outage are dropped; they are measured again when the scan resumes"
            );
            self.held = Held::default();
        }
    }

    /// Runs a store call until it succeeds, waiting with backoff while the error is one that
    /// can pass (and reporting the engine degraded meanwhile). Gives up when shutdown is
    /// asked for: the database then still holds the last state it took, which the next start
    /// recovers from.
    pub(super) async fn durable<T, F, Fut>(&self, what: &str, f: F) -> Result<T, StoreError>
    where
        F: Fn(Store) -> Fut,
        Fut: std::future::Future<Output = Result<T, StoreError>>,
    {
        let backoff = Backoff::new(Duration::from_millis(250), self.cfg.storage_retry_max);
        let mut delay = backoff.first;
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
                    delay = backoff.after(delay);
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// While the database refuses writes (or the instrument lock is not held): the device
    /// stops, the shutter closes, the engine reports itself degraded and the live progress
    /// says suspended with the cause; every backoff step tries to commit the held segments
    /// and then to record the outage, and the first step where both succeed ends it. `Ok`
    /// means the scan continues from its last committed segment; an abort or a pause asked
    /// for meanwhile, or a shutdown, is returned as the stop it is.
    pub(super) async fn storage_outage(
        &mut self,
        scan: i64,
        run: i64,
        kind: &'static str,
        first: String,
    ) -> Result<(), Stop> {
        let began = Instant::now();
        let mut cause = first;
        tracing::error!(scan, cause = %cause, "scan suspended until the database takes writes again");
        let _ = self.bounded("STOP", self.dev.stop()).await;
        self.close_shutter().await;
        let backoff = Backoff::new(Duration::from_millis(500), self.cfg.storage_retry_max);
        let mut delay = backoff.first;
        let mut abort: Option<String> = None;
        let mut pause = false;
        loop {
            self.degraded.send_replace(Some(format!("{kind}: {cause}")));
            let why = format!("suspended: {kind}: {cause}");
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
            delay = backoff.after(delay);
            if let Some(why) = self.lock_problem() {
                cause = why;
                continue;
            }
            match self.flush_held().await {
                Ok(true) => {}
                Ok(false) => {
                    cause = format!(
                        "{}; {} held in memory",
                        self.held.cause,
                        self.held.describe()
                    );
                    continue;
                }
                Err(e) => return Err(Stop::Failed(format!("store: {e}"))),
            }
            let lasted = began.elapsed().as_secs_f64();
            let msg = format!("{kind} error: {cause}");
            match self
                .store
                .record_past_interruption(scan, Some(run), kind, None, &msg, lasted)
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
}
