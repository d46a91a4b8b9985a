//! One sweep of a segment: the move to its start, the event stream, calibrated samples.

use super::scan::{fnv, Ctx};
use super::{Engine, Stop};
use crate::acquisition::calibration::Calibration;
use crate::acquisition::path::Segment;
use crate::device::{AxisPositions, DeviceError, RawSample, SampleStatus, SweepEvent, SweepPath};
use crate::store::codec::{StoredSample, FLAG_BLIND, FLAG_SATURATED};

pub(super) enum SweepResult {
    Complete {
        samples: Vec<StoredSample>,
        lamp_end: f64,
    },
    Incomplete(DeviceError),
}

impl Engine {
    /// One sweep of a segment; collects and calibrates its samples.
    pub(super) async fn sweep(
        &mut self,
        ctx: &mut Ctx,
        seg: &Segment,
    ) -> Result<SweepResult, Stop> {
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
                    *slot = Some(stored_sample(&ctx.cal, &s));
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
                    return Ok(self.device_reset(ctx, seg, &reason).await);
                }
                SweepEvent::SegmentEnd { .. } => {}
                SweepEvent::End { lamp_end_a, .. } => {
                    return Ok(sweep_end(got, seg, lamp_end_a));
                }
            }
        }
    }

    /// A device reset during the sweep: recorded as an event (the suspension that follows
    /// records the outage), and the segment is measured again in full once the device is set
    /// up, since the samples after a reset were taken with its power-up settings.
    async fn device_reset(&self, ctx: &Ctx, seg: &Segment, reason: &str) -> SweepResult {
        let id = self
            .store
            .begin_interruption(
                ctx.scan,
                Some(ctx.run),
                "device_reset",
                Some(seg.index),
                reason,
            )
            .await;
        if let Ok(id) = id {
            let _ = self.store.end_interruption(id).await;
        }
        let _ = self.bounded("STOP", self.dev.stop()).await;
        SweepResult::Incomplete(DeviceError::Transport(format!(
            "device reset during segment {}: {reason}",
            seg.index
        )))
    }
}

/// A raw sample as stored: calibrated to BSDF (NaN where the calibration cannot) and flagged.
fn stored_sample(cal: &Calibration, s: &RawSample) -> StoredSample {
    let outgoing = s.outgoing;
    let mut flags = 0u8;
    match s.status {
        SampleStatus::Ok => {}
        SampleStatus::Saturated => flags |= FLAG_SATURATED,
        SampleStatus::Blind => flags |= FLAG_BLIND,
    }
    let bsdf = cal
        .bsdf(s.signal, s.range, outgoing.dir())
        .unwrap_or(f64::NAN);
    StoredSample {
        seq: s.seq.min(u32::MAX as u64) as u32,
        time_s: s.time_s,
        outgoing,
        raw: s.signal,
        range: s.range,
        bsdf,
        flags,
    }
}

/// The end of a sweep: complete if every planned sample came.
fn sweep_end(got: Vec<Option<StoredSample>>, seg: &Segment, lamp_end: f64) -> SweepResult {
    let missing = got.iter().filter(|s| s.is_none()).count();
    if missing > 0 {
        return SweepResult::Incomplete(DeviceError::BadReply {
            verb: "SWEEP".into(),
            detail: format!(
                "segment {}: {missing} of {} samples missing",
                seg.index, seg.points
            ),
        });
    }
    SweepResult::Complete {
        samples: got.into_iter().flatten().collect(),
        lamp_end,
    }
}
