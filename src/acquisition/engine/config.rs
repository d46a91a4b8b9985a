//! The engine's tuning and its start-up policy.

use serde::{Deserialize, Serialize};
use std::time::Duration;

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
    /// Measured segments held in memory, in order, while the database refuses writes (the
    /// scan keeps measuring); holding this many suspends the scan until the database takes
    /// them. At least one is always held.
    pub outage_segments: usize,
    /// The same bound in bytes of held samples.
    pub outage_bytes: usize,
    /// Bound on one attempt to commit held segments: a database that does not answer keeps
    /// the next segment waiting no longer than this.
    pub outage_probe: Duration,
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
            outage_segments: 200,
            outage_bytes: 64 << 20,
            outage_probe: Duration::from_secs(2),
            clock_factor: 1.0,
            instrument: None,
        }
    }
}
