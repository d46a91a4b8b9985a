//! Database writes through an outage: retried with backoff while the engine reports itself
//! degraded, and the scan suspended until the database takes writes again.

use super::{Engine, RunCommand, Stop};
use crate::acquisition::state::RunState;
use crate::store::{Store, StoreError};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// A storage error in words for the operator: the cause first.
fn storage_cause(e: &StoreError) -> String {
    if e.is_disk_full() {
        format!("disk full: {e}")
    } else {
        e.to_string()
    }
}

impl Engine {
    /// Runs a store call until it succeeds, waiting with backoff while the error is one that
    /// can pass (and reporting the engine degraded meanwhile). Gives up when shutdown is
    /// asked for: the database then still holds the last state it took, which the next start
    /// recovers from.
    pub(super) async fn durable<T, F, Fut>(&self, what: &str, f: F) -> Result<T, StoreError>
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

    /// While the database refuses writes: the device stops, the shutter closes, the engine
    /// reports itself degraded and the live progress says suspended with the cause; every
    /// backoff step tries to record the outage, and the first write that succeeds ends it.
    /// `Ok` means the scan continues from its last committed segment; an abort or a pause
    /// asked for meanwhile, or a shutdown, is returned as the stop it is.
    pub(super) async fn storage_outage(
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
}
