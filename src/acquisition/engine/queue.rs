//! The queue loop: start-up recovery of unfinished scans, the FIFO, commands while idle.

use super::{Engine, EngineError, Mode, ResumePolicy, RunCommand, AWAITING_OPERATOR};
use crate::acquisition::state::RunState;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// One log line per scan state change.
pub(super) fn log_state(scan: i64, s: RunState, why: Option<&str>) {
    let why = why.unwrap_or("");
    match s {
        RunState::Failed | RunState::Aborted | RunState::Suspended => {
            tracing::warn!(scan, state = %s, reason = why, "scan {s}")
        }
        _ => tracing::info!(scan, state = %s, reason = why, "scan {s}"),
    }
}

impl Engine {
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
                    if !self.wait_idle().await? {
                        return Ok(());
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
                    if !self.wait_idle().await? {
                        return Ok(());
                    }
                }
            }
        }
    }

    /// Waits up to half a second for a command while idle and handles it. False when the
    /// command channel has closed (no handle is left).
    async fn wait_idle(&mut self) -> Result<bool, EngineError> {
        match tokio::time::timeout(Duration::from_millis(500), self.commands.recv()).await {
            Ok(Some(c)) => self.idle_command(c).await?,
            Ok(None) => return Ok(false),
            Err(_) => {}
        }
        Ok(true)
    }

    /// Deals with every scan a previous process left running: resumes it, or leaves it
    /// paused for the operator ([`ResumePolicy`]); finishes `stopping` ones as aborted.
    pub(super) async fn recover(&mut self) -> Result<(), EngineError> {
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
    pub(super) async fn device_answers(&self) -> bool {
        self.bounded("STATUS", self.dev.status()).await.is_ok()
    }

    pub(super) async fn drain_idle_commands(&mut self) -> Result<(), EngineError> {
        while let Ok(c) = self.commands.try_recv() {
            self.idle_command(c).await?;
        }
        Ok(())
    }

    /// A command that arrives while no scan is running.
    pub(super) async fn idle_command(&mut self, c: RunCommand) -> Result<(), EngineError> {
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

    /// Writes a scan's state (retrying while the database refuses) and logs the change.
    pub(super) async fn record_state(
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
}
