//! Putting scans in the queue: submission, continuing a stopped scan, forcing a stuck one out.

use super::EngineError;
use crate::acquisition::check::check;
use crate::acquisition::duration::DurationModel;
use crate::acquisition::kinematics::InstrumentModel;
use crate::acquisition::plan::{PlanFormat, ScanPlan};
use crate::acquisition::state::RunState;
use crate::store::pabopto_io::Block;
use crate::store::{NewScan, ScanRecord, ScanSource, Store};
use serde::{Deserialize, Serialize};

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
pub(super) struct StoredPlan {
    pub(super) plan: ScanPlan,
    pub(super) instrument: InstrumentModel,
    /// The plan's (incident, hemisphere) blocks, so the store can export the scan without
    /// knowing what a plan is (`store::pabopto_io::blocks_of`).
    #[serde(default)]
    pub(super) blocks: Vec<Block>,
}

impl StoredPlan {
    pub(super) fn new(plan: &ScanPlan, instrument: &InstrumentModel) -> StoredPlan {
        StoredPlan {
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
        }
    }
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
    let stored = StoredPlan::new(plan, instrument);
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
