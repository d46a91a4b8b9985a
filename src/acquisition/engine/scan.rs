//! One scan's run: its layout on the device, its calibration, the order of its segments
//! (coarse passes, then the peak patch they place) and the progress it publishes.

use super::queue::log_state;
use super::submission::{scan_plan, StoredPlan};
use super::{Engine, EngineError, Progress, ResumePolicy, Stop, AWAITING_OPERATOR};
use crate::acquisition::calibration::Calibration;
use crate::acquisition::duration::{self, home_position, DurationModel};
use crate::acquisition::kinematics::InstrumentModel;
use crate::acquisition::path::{self, BlockLayout, Pass, Segment};
use crate::acquisition::peak::find_peak;
use crate::acquisition::plan::ScanPlan;
use crate::acquisition::state::RunState;
use crate::bsdf::Hemisphere;
use crate::device::AxisPositions;
use crate::store::codec::StoredSample;
use crate::store::ScanRecord;
use std::collections::{HashMap, HashSet};
use std::time::Instant;

/// Per-run context.
pub(super) struct Ctx {
    pub(super) scan: i64,
    pub(super) run: i64,
    pub(super) plan: ScanPlan,
    pub(super) model: InstrumentModel,
    pub(super) cal: Calibration,
    pub(super) plan_key: u64,
    pub(super) total: u64,
    pub(super) done: u64,
    pub(super) run_started: Instant,
    /// The plan's segments, the ones committed, and the peak patches placed so far (by
    /// block): what the remaining-time model walks.
    pub(super) layouts: Vec<BlockLayout>,
    pub(super) committed: HashSet<u32>,
    pub(super) patches: HashMap<u32, Vec<Segment>>,
    /// Samples of the coarse segments this run measured, by segment, until their block's
    /// peak patch is placed: the patch is found from them (bit for bit what the store would
    /// give back) without reading the database, which may not be answering.
    pub(super) coarse_measured: HashMap<u32, Vec<StoredSample>>,
    /// Where the head is after the last committed segment.
    pub(super) at: AxisPositions,
    /// Device seconds per wall second.
    pub(super) clock_factor: f64,
    /// Model time left when this run started, and now (wall seconds).
    pub(super) remaining_at_start_s: f64,
    pub(super) remaining_model_s: f64,
    pub(super) paused_requested: bool,
    /// What the engine last set the shutter to.
    pub(super) shutter_open: bool,
}

impl Ctx {
    /// Re-costs what is left with the duration model: actual patches where placed.
    pub(super) fn refresh_remaining(&mut self) {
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

/// FNV-1a, for a stable per-plan key the simulator can derive samples from.
pub(super) use crate::rng::fnv1a as fnv;

impl Engine {
    pub(super) async fn set_state(
        &self,
        ctx: &Ctx,
        s: RunState,
        why: Option<&str>,
    ) -> Result<(), Stop> {
        self.store.set_scan_state(ctx.scan, s.as_str(), why).await?;
        log_state(ctx.scan, s, why);
        self.publish(ctx, s);
        Ok(())
    }

    /// Publishes progress. The ETA is the duration model's wall time left (with the actual
    /// peak patches once the coarse passes have placed them), at the pace this run has kept
    /// against the model so far ([`duration::live_eta_s`]). Before any segment is done it is
    /// the model's figure itself, the one `plan check` and the queued scan's view give.
    pub(super) fn publish(&self, ctx: &Ctx, state: RunState) {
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
    pub(super) async fn run_scan(
        &mut self,
        rec: ScanRecord,
        reason: &str,
    ) -> Result<(), EngineError> {
        let scan = rec.id;
        let run = self.start_run(scan, reason).await?;
        tracing::info!(scan, run, reason, material = %rec.material, "scan started");
        let mut rec = rec;
        let outcome = loop {
            let (kind, cause) = match self.prepare_and_measure(&rec, run).await {
                Err(Stop::Storage(e)) => ("storage", super::storage::storage_cause(&e)),
                Err(Stop::Outage { kind, cause }) => (kind, cause),
                other => break other,
            };
            match self.storage_outage(scan, run, kind, cause).await {
                Ok(()) => {
                    rec = self
                        .durable(
                            "reading the scan back",
                            |st| async move { st.scan(scan).await },
                        )
                        .await?;
                }
                Err(stop) => break Err(stop),
            }
        };
        // Held segments left over (a shutdown or an abort during the outage) are measured
        // again when the scan resumes.
        self.drop_held(scan);
        // No segment is measured until the next one starts.
        self.close_shutter().await;
        let (end, why) = self.end_of(outcome);
        self.finish_run(scan, run, end, why).await
    }

    /// Records a new run of `scan` and ends whatever interruption held it.
    async fn start_run(&self, scan: i64, reason: &str) -> Result<i64, EngineError> {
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
        Ok(run)
    }

    /// The state a run's outcome leaves the scan in, and why.
    fn end_of(&self, outcome: Result<(), Stop>) -> (RunState, Option<String>) {
        match outcome {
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
            Err(Stop::Outage { kind, cause }) => {
                (RunState::Failed, Some(format!("{kind}: {cause}")))
            }
        }
    }

    /// Records how the run ended (an interruption unless done, the scan's state, the run's
    /// end) and publishes the final state.
    async fn finish_run(
        &self,
        scan: i64,
        run: i64,
        end: RunState,
        why: Option<String>,
    ) -> Result<(), EngineError> {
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

    /// Homes, calibrates (or reuses the scan's calibration) and measures what is not stored.
    pub(super) async fn prepare_and_measure(
        &mut self,
        rec: &ScanRecord,
        run: i64,
    ) -> Result<(), Stop> {
        let (plan, stored_model) = scan_plan(rec).map_err(|e| Stop::Failed(e.to_string()))?;
        let model = self.run_model(rec, &plan, stored_model).await?;
        self.store
            .set_scan_state(rec.id, RunState::Running.as_str(), None)
            .await?;
        let dev = self.dev.clone();
        self.home(&dev)
            .await
            .map_err(|e| Stop::Failed(format!("homing failed: {e}")))?;
        let cal = self.scan_calibration(rec, &plan, &model).await?;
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
            // A scan never measured may just have been laid out again (`run_model`).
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
            coarse_measured: HashMap::new(),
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
            self.measure_block(&mut ctx, b, &committed).await?;
        }
        // Every segment is measured; the scan is done once the database has them all.
        if !self.flush_held().await? {
            return Err(Stop::Outage {
                kind: "storage",
                cause: format!(
                    "{}; the scan's last segments are held in memory until the database takes them",
                    self.held_cause()
                ),
            });
        }
        Ok(())
    }

    /// The instrument model the run lays its segments out on. A scan not measured yet is laid
    /// out on the device it runs on: it may have been submitted while the instrument was
    /// unreachable, against the nominal model; its stored plan and total are rewritten.
    async fn run_model(
        &self,
        rec: &ScanRecord,
        plan: &ScanPlan,
        stored_model: Option<InstrumentModel>,
    ) -> Result<InstrumentModel, Stop> {
        let device_model = self.instrument();
        Ok(match stored_model {
            Some(m) if rec.done_samples == 0 && m != device_model => {
                let stored = StoredPlan::new(plan, &device_model);
                let total: u64 = path::layout(plan, &device_model)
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
        })
    }

    /// The scan's stored calibration, or a new one (stored with the device's identity).
    async fn scan_calibration(
        &self,
        rec: &ScanRecord,
        plan: &ScanPlan,
        model: &InstrumentModel,
    ) -> Result<Calibration, Stop> {
        if let Some(c) = rec
            .calibration_json
            .as_deref()
            .and_then(|j| serde_json::from_str::<Calibration>(j).ok())
        {
            return Ok(c);
        }
        let c = self
            .calibrate(plan, model)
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
        Ok(c)
    }

    /// Measures a block's segments not yet committed: its coarse passes, then the peak patch
    /// they place.
    async fn measure_block(
        &mut self,
        ctx: &mut Ctx,
        b: &BlockLayout,
        committed: &HashSet<u32>,
    ) -> Result<(), Stop> {
        for seg in &b.coarse {
            if !committed.contains(&seg.index) {
                self.segment(ctx, seg).await?;
            }
        }
        if b.peak_rows == 0 {
            return Ok(());
        }
        let rows_left = (0..b.peak_rows).any(|r| !committed.contains(&(b.first_peak_index + r)));
        if !rows_left {
            return Ok(());
        }
        let rows = self.peak_rows(ctx, b).await?;
        for s in &b.coarse {
            ctx.coarse_measured.remove(&s.index);
        }
        // The patch is placed: cost it where it is from now on.
        let before = ctx.remaining_model_s;
        ctx.patches.insert(b.block, rows.clone());
        ctx.refresh_remaining();
        // Re-costing is not work done: keep the pace measurement continuous.
        ctx.remaining_at_start_s += ctx.remaining_model_s - before;
        self.publish(ctx, RunState::Running);
        for seg in &rows {
            if !committed.contains(&seg.index) {
                self.segment(ctx, seg).await?;
            }
        }
        Ok(())
    }

    /// The dense patch of a block, centred on the peak of its stored coarse samples.
    pub(super) async fn peak_rows(&self, ctx: &Ctx, b: &BlockLayout) -> Result<Vec<Segment>, Stop> {
        let Some(peak) = ctx.plan.peak else {
            return Ok(Vec::new());
        };
        // The block's coarse samples in segment order: from this run's memory, and from the
        // store only for segments an earlier run measured.
        let mut by_segment: Vec<(u32, Vec<StoredSample>)> = Vec::new();
        if !b
            .coarse
            .iter()
            .all(|s| ctx.coarse_measured.contains_key(&s.index))
        {
            by_segment = self
                .store
                .segments(ctx.scan, Some(b.block))
                .await?
                .into_iter()
                .filter(|s| s.pass == Pass::Coarse.as_str())
                .filter(|s| !ctx.coarse_measured.contains_key(&s.seg_index))
                .map(|s| (s.seg_index, s.samples))
                .collect();
        }
        for s in &b.coarse {
            if let Some(samples) = ctx.coarse_measured.get(&s.index) {
                by_segment.push((s.index, samples.clone()));
            }
        }
        by_segment.sort_by_key(|(i, _)| *i);
        let coarse: Vec<StoredSample> = by_segment.into_iter().flat_map(|(_, s)| s).collect();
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
}
