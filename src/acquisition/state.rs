//! Run states and the transitions between them.
//!
//! The state machine is explicit so that every state has a documented way out, including the
//! stuck ones: a `pausing` or `stopping` run whose device never answers is forced out by
//! [`RunState::force`], and a process that died leaves `running`-like states that start-up
//! recovery turns back into a run ([`RunState::resumable_after_crash`]).

use serde::{Deserialize, Serialize};
use std::fmt;

/// The state of a scan in the run engine.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunState {
    /// Waiting in the FIFO queue for the device.
    Queued,
    /// Measuring.
    Running,
    /// Asked to pause; finishes the current segment first.
    Pausing,
    /// Paused by the operator at a segment boundary; resumes on request.
    Paused,
    /// Paused by a suspender (lamp drift, saturation, lost communication); resumes by itself
    /// on recovery.
    Suspended,
    /// Asked to abort; stops the device and keeps what was committed.
    Stopping,
    /// Every planned segment is stored.
    Done,
    /// Ended early on request; data kept, reason recorded. Can be continued as a new run.
    Aborted,
    /// Ended by an error the engine could not recover from. Can be continued as a new run.
    Failed,
}

/// Why a transition was refused.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("a scan cannot go from {from} to {to}")]
pub struct TransitionError {
    pub from: RunState,
    pub to: RunState,
}

impl RunState {
    pub const ALL: [RunState; 9] = [
        RunState::Queued,
        RunState::Running,
        RunState::Pausing,
        RunState::Paused,
        RunState::Suspended,
        RunState::Stopping,
        RunState::Done,
        RunState::Aborted,
        RunState::Failed,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            RunState::Queued => "queued",
            RunState::Running => "running",
            RunState::Pausing => "pausing",
            RunState::Paused => "paused",
            RunState::Suspended => "suspended",
            RunState::Stopping => "stopping",
            RunState::Done => "done",
            RunState::Aborted => "aborted",
            RunState::Failed => "failed",
        }
    }

    pub fn parse(s: &str) -> Option<RunState> {
        RunState::ALL.into_iter().find(|r| r.as_str() == s)
    }

    /// The run is over; only [`RunState::continuable`] ones may start again.
    pub fn is_final(self) -> bool {
        matches!(self, RunState::Done | RunState::Aborted | RunState::Failed)
    }

    /// An aborted or failed scan may be continued as a new run, as labs do after an abort.
    pub fn continuable(self) -> bool {
        matches!(self, RunState::Aborted | RunState::Failed)
    }

    /// States a scan can only be in while a process is working on it: found at start-up, they
    /// mean the process died, and the scan resumes from its last checkpoint.
    pub fn resumable_after_crash(self) -> bool {
        matches!(
            self,
            RunState::Running | RunState::Pausing | RunState::Suspended | RunState::Stopping
        )
    }

    /// Whether `self -> to` is allowed.
    pub fn can_go(self, to: RunState) -> bool {
        use RunState::*;
        match (self, to) {
            (Queued, Running | Aborted) => true,
            (Running, Pausing | Suspended | Stopping | Done | Failed) => true,
            (Pausing, Paused | Stopping | Failed | Suspended) => true,
            (Paused, Running | Stopping | Aborted) => true,
            (Suspended, Running | Stopping | Failed | Pausing) => true,
            (Stopping, Aborted | Failed) => true,
            // Requeued when the engine shuts down between segments.
            (Running | Pausing | Suspended, Queued) => true,
            // A paused scan left by a previous process is requeued on resume.
            (Paused, Queued) => true,
            // Continue as a new run.
            (Aborted | Failed, Queued) => true,
            _ => false,
        }
    }

    /// The transition, or why not.
    pub fn go(self, to: RunState) -> Result<RunState, TransitionError> {
        if self.can_go(to) {
            Ok(to)
        } else {
            Err(TransitionError { from: self, to })
        }
    }

    /// The way out of a stuck state: where a forced stop lands from here.
    pub fn force(self) -> RunState {
        match self {
            RunState::Done => RunState::Done,
            RunState::Failed => RunState::Failed,
            _ => RunState::Aborted,
        }
    }
}

impl fmt::Display for RunState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_every_state_has_a_way_out() {
        for s in RunState::ALL {
            assert_eq!(RunState::parse(s.as_str()), Some(s));
            assert!(s.force().is_final());
            if !s.is_final() {
                assert!(
                    RunState::ALL.iter().any(|&t| s.can_go(t) && t != s),
                    "{s} is a dead end"
                );
            }
        }
    }

    #[test]
    fn lifecycle() {
        use RunState::*;
        let path = [
            Queued, Running, Pausing, Paused, Running, Suspended, Running, Done,
        ];
        for w in path.windows(2) {
            assert!(w[0].go(w[1]).is_ok(), "{} -> {}", w[0], w[1]);
        }
        assert!(Done.go(Running).is_err());
        assert!(Done.go(Queued).is_err());
        assert!(Aborted.go(Queued).is_ok() && Failed.go(Queued).is_ok());
        assert!(Running.resumable_after_crash() && !Paused.resumable_after_crash());
    }
}
