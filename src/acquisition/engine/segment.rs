//! One segment: the lamp check before it, its sweep, the suspensions and retries its result
//! calls for, commands meanwhile, and the commit that is its checkpoint (or, while the
//! database does not take writes, its place in the held segments, `storage`).

use super::scan::Ctx;
use super::suspenders::Suspender;
use super::sweep::SweepResult;
use super::{Engine, RunCommand, Stop};
use crate::acquisition::path::{Pass, Segment};
use crate::acquisition::state::RunState;
use crate::store::codec::{StoredSample, FLAG_SATURATED};
use crate::store::SegmentRow;

impl Engine {
    /// Measures and commits one segment, suspending and retrying as the suspenders demand.
    pub(super) async fn segment(&mut self, ctx: &mut Ctx, seg: &Segment) -> Result<(), Stop> {
        let mut saturated_tries = 0u32;
        let mut comms_tries = 0u32;
        loop {
            // Another daemon has the instrument: nothing is measured until it is ours again.
            if self.instrument_taken() {
                return Err(Stop::Outage {
                    kind: "instrument_lock",
                    cause: self.lock_problem().unwrap_or_default(),
                });
            }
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

    /// Handles commands that arrive while a segment runs. Returns a stop for an abort.
    pub(super) async fn on_command(&mut self, ctx: &mut Ctx, c: RunCommand) -> Result<(), Stop> {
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

    /// Waits in `paused` for resume or abort.
    pub(super) async fn paused(&mut self, ctx: &mut Ctx) -> Result<(), Stop> {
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

    pub(super) async fn commit(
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
        // Segments held through an outage go first: the database takes them in order.
        let refused = if !self.flush_held().await? {
            Some(self.held_cause().to_string())
        } else if let Some(why) = self.lock_problem() {
            Some(why)
        } else {
            match self
                .store
                .commit_segment(ctx.scan, Some(ctx.run), &row, samples)
                .await
            {
                Ok(()) => None,
                Err(e) if e.is_transient() => Some(super::storage::storage_cause(&e)),
                Err(e) => return Err(e.into()),
            }
        };
        ctx.done += samples.len() as u64;
        ctx.committed.insert(seg.index);
        if seg.pass == Pass::Coarse {
            ctx.coarse_measured.insert(seg.index, samples.to_vec());
        }
        ctx.at = seg.end();
        ctx.refresh_remaining();
        let state = if ctx.paused_requested {
            RunState::Pausing
        } else {
            RunState::Running
        };
        if let Some(cause) = refused {
            // Held: the scan goes on measuring (the progress carries the cause).
            self.publish(ctx, state);
            return self.hold(ctx.scan, ctx.run, row, samples.to_vec(), cause);
        }
        // Another process (`goniod scan abort`) may have forced the scan out of its state:
        // honour it at this checkpoint (a database that stops answering here is the next
        // commit's concern).
        match self.store.scan(ctx.scan).await {
            Ok(now)
                if now.state == RunState::Aborted.as_str()
                    || now.state == RunState::Failed.as_str() =>
            {
                let _ = self.bounded("STOP", self.dev.stop()).await;
                return Err(Stop::Aborted(
                    now.state_reason
                        .unwrap_or_else(|| "aborted from another process".into()),
                ));
            }
            Ok(_) => {}
            Err(e) if e.is_transient() => {}
            Err(e) => return Err(e.into()),
        }
        self.publish(ctx, state);
        Ok(())
    }
}
