//! The handle on a spawned engine.

use super::{EngineError, Progress, RunCommand};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use tokio::sync::{mpsc, watch};

/// A handle on a spawned engine.
pub struct EngineHandle {
    pub(super) commands: mpsc::Sender<RunCommand>,
    pub(super) progress: watch::Receiver<Option<Progress>>,
    pub(super) degraded: watch::Receiver<Option<String>>,
    pub(super) stopping: Arc<AtomicBool>,
    pub(super) task: tokio::task::JoinHandle<Result<(), EngineError>>,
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
