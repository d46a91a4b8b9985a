//! One segment of a sweep as it arrives: samples put in order, missing ones asked for again,
//! the SWEEP and RESEND replies, and the deadlines that check on a quiet device.

use super::link::{Feed, Inner};
use super::lock;
use super::sweep::{SweepRun, MAX_RESTARTS};
use crate::device::goniometer::{DeviceError, DeviceEvent, SweepEvent};
use crate::device::protocol::{ErrorCode, Outcome, SampleFrame};
use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use tokio::sync::oneshot;
use tokio::time::Instant;

/// Per-segment bookkeeping.
pub(super) struct Seg {
    pub(super) index: u32,
    pub(super) count: u32,
    /// Next index to deliver.
    pub(super) next: u32,
    /// Sequence number of index 0 of this segment.
    pub(super) seq_base: u64,
    pub(super) held: BTreeMap<u32, SampleFrame>,
    pub(super) end: Option<u32>,
    /// A resend in flight: (first index, count, tag, reply deadline, reply).
    pub(super) resend: Option<(u32, u32, u32, Instant, oneshot::Receiver<Outcome>)>,
    /// After a resend was accepted: no new one before this instant, so the resent lines
    /// have time to arrive.
    pub(super) resend_quiet_until: Option<Instant>,
    /// Last index of the accepted resend.
    pub(super) resend_last: Option<u32>,
    /// Reply to the SWEEP request (tag, receiver), until it arrives.
    pub(super) start_reply: Option<(u32, oneshot::Receiver<Outcome>)>,
    /// Times the segment was stopped and started again at `next` (see `restart`).
    pub(super) restarts: u32,
    /// `next` when the last restart began: a restart that got further resets the count,
    /// so only restarts that make no progress use up [`MAX_RESTARTS`].
    pub(super) restarted_at: u32,
    /// END lines still to come from sweeps stopped for a restart.
    pub(super) stale_ends: u32,
}

impl Seg {
    /// Whether another restart is allowed: it got further since the last one, or fewer than
    /// [`MAX_RESTARTS`] restarts in a row made no progress.
    pub(super) fn may_restart(&self) -> bool {
        self.next > self.restarted_at || self.restarts < MAX_RESTARTS
    }
}

impl Seg {
    /// Gives up on the SWEEP reply and any RESEND reply still awaited, and removes their tags
    /// from the driver's table: a reply that was lost must not leave its entry behind.
    pub(super) fn forget_replies(&mut self, inner: &Inner) {
        let mut pending = lock(&inner.pending);
        if let Some((tag, _)) = self.start_reply.take() {
            pending.remove(&tag);
        }
        if let Some((_, _, tag, _, _)) = self.resend.take() {
            pending.remove(&tag);
        }
    }
}

/// The deadlines a running segment keeps.
struct Clocks {
    /// No line for this long: ask whether the device is still sweeping.
    idle: Instant,
    /// Idle checks in a row that found nothing new.
    quiet_checks: u32,
    /// The segment as a whole: past this the device is asked whether it is still sweeping.
    /// Lines that keep arriving (resent duplicates, stale samples) move `idle` but never this.
    segment: Instant,
    /// `seg.next` when the segment deadline was last checked or moved.
    next_at_check: u32,
}

impl SweepRun {
    /// Runs one segment to its end: every sample delivered in order (or declared a gap),
    /// then its `SegmentEnd`. Each `select!` branch is handled by its own method below.
    pub(super) async fn run_segment(&mut self, seg: &mut Seg) -> Result<(), DeviceError> {
        self.start_segment(seg).await?;
        let idle = self.inner.cfg.sweep_idle;
        let first = Instant::now() + self.segment_budget(seg);
        let mut clocks = Clocks {
            idle: first,
            quiet_checks: 0,
            segment: first,
            next_at_check: seg.next,
        };
        while !(seg.next >= seg.count && seg.end.is_some()) {
            let start_reply = async {
                match seg.start_reply.as_mut() {
                    Some((_, rx)) => rx.await.ok(),
                    None => std::future::pending().await,
                }
            };
            // `None`: the reply timed out (a damaged line); `Some(None)`: the link closed.
            let resend_reply = async {
                match seg.resend.as_mut() {
                    Some((_, _, _, deadline, rx)) => tokio::time::timeout_at(*deadline, rx)
                        .await
                        .ok()
                        .map(|r| r.ok()),
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                biased;
                _ = self.out.closed() => {
                    // Nobody reads the stream any more: end now (the caller stops the device)
                    // instead of waiting for the next sample to find out.
                    return Err(DeviceError::Stopped("sweep stream dropped".into()));
                }
                r = start_reply => self.on_start_reply(seg, r, &mut clocks).await?,
                r = resend_reply => self.on_resend_reply(seg, r, &mut clocks).await?,
                f = self.feed.recv() => {
                    let Some(f) = f else { return Err(DeviceError::Closed) };
                    clocks.idle = Instant::now() + idle;
                    clocks.quiet_checks = 0;
                    self.on_feed(seg, f, &mut clocks).await?;
                }
                _ = tokio::time::sleep_until(seg.resend_quiet_until.unwrap_or(clocks.idle)), if seg.resend_quiet_until.is_some() => {
                    // Resent lines should have arrived by now; whatever is still missing is
                    // asked for again.
                    seg.resend_quiet_until = None;
                    seg.resend_last = None;
                    self.request_missing(seg).await?;
                }
                _ = tokio::time::sleep_until(clocks.segment) => self.on_segment_deadline(seg, &mut clocks).await?,
                _ = tokio::time::sleep_until(clocks.idle) => self.on_idle(seg, &mut clocks).await?,
            }
        }
        let count = seg.end.unwrap_or(seg.count);
        self.emit(SweepEvent::SegmentEnd {
            segment: seg.index,
            count,
        })
        .await
    }

    /// Stops the device, sweeps on from the first sample not delivered, and gives the
    /// segment a fresh budget.
    async fn restart_checked(
        &mut self,
        seg: &mut Seg,
        clocks: &mut Clocks,
    ) -> Result<(), DeviceError> {
        let (_, sweeping) = self.inner.status().await?;
        self.restart(seg, sweeping).await?;
        clocks.segment = Instant::now() + self.segment_budget(seg);
        clocks.next_at_check = seg.next;
        Ok(())
    }

    /// The SWEEP request's reply (`None`: the link closed).
    async fn on_start_reply(
        &mut self,
        seg: &mut Seg,
        r: Option<Outcome>,
        clocks: &mut Clocks,
    ) -> Result<(), DeviceError> {
        seg.start_reply = None;
        match r {
            Some(Outcome::Ok(_)) => Ok(()),
            Some(Outcome::Err {
                code: ErrorCode::Busy,
                ..
            }) if seg.may_restart() => {
                // The device still ran an earlier sweep of this segment (a STOP and a restart
                // crossed its end on the wire): stop it and sweep again from the first sample
                // not delivered.
                self.restart_checked(seg, clocks).await
            }
            Some(Outcome::Err { code, text }) => Err(DeviceError::Device {
                verb: "SWEEP".into(),
                code,
                text,
            }),
            None => Err(DeviceError::Closed),
        }
    }

    /// A RESEND request's reply: `None` when it timed out, `Some(None)` when the link closed.
    async fn on_resend_reply(
        &mut self,
        seg: &mut Seg,
        r: Option<Option<Outcome>>,
        clocks: &mut Clocks,
    ) -> Result<(), DeviceError> {
        let Some((first, count, tag, _, _)) = seg.resend.take() else {
            return Ok(());
        };
        match r {
            Some(Some(Outcome::Ok(_))) => {
                seg.resend_quiet_until = Some(Instant::now() + self.inner.cfg.reply_timeout);
                seg.resend_last = Some(first + count - 1);
                Ok(())
            }
            Some(Some(Outcome::Err {
                code: ErrorCode::Gone,
                ..
            })) => {
                if seg.may_restart() {
                    // Out of the replay buffer, but not lost: measure them again by sweeping
                    // on from the first missing index.
                    self.restart_checked(seg, clocks).await
                } else {
                    self.declare_gap(seg, first, count).await
                }
            }
            Some(Some(Outcome::Err { code, text })) => Err(DeviceError::Device {
                verb: "RESEND".into(),
                code,
                text,
            }),
            Some(None) => Err(DeviceError::Closed),
            None => {
                // Reply lost: forget the tag and ask again (RESEND is idempotent).
                lock(&self.inner.pending).remove(&tag);
                self.inner.event(DeviceEvent::Retried {
                    verb: "RESEND".into(),
                    attempt: 2,
                });
                self.request_missing(seg).await
            }
        }
    }

    /// What the reader handed on: a sample, an END, a throttle notice or a device reset.
    async fn on_feed(
        &mut self,
        seg: &mut Seg,
        f: Feed,
        clocks: &mut Clocks,
    ) -> Result<(), DeviceError> {
        match f {
            Feed::Sample(s)
                if s.segment == seg.index
                    && s.index < seg.count
                    && s.seq == seg.seq_base + s.index as u64 =>
            {
                self.on_sample(seg, s).await
            }
            // Stale (an earlier segment or sweep) or damaged beyond recognition.
            Feed::Sample(_) => Ok(()),
            Feed::End { segment, count } if segment == seg.index => self.on_end(seg, count).await,
            Feed::End { .. } | Feed::Throttle => Ok(()),
            Feed::Reset => {
                self.resume_after_reset(seg).await?;
                clocks.segment = Instant::now() + self.segment_budget(seg);
                Ok(())
            }
        }
    }

    /// A sample of this segment: held, delivered as far as the order allows, and what is
    /// still missing before it asked for.
    async fn on_sample(&mut self, seg: &mut Seg, s: SampleFrame) -> Result<(), DeviceError> {
        if s.index < seg.next || seg.held.contains_key(&s.index) {
            // A duplicate (resend overlap or resumed segment), dropped.
            return Ok(());
        }
        if seg.held.len() >= self.inner.cfg.reorder_window {
            // Cannot hold more: what is missing before the window is declared a gap rather
            // than stalling the sweep.
            let first_held = seg.held.keys().next().copied().unwrap_or(seg.next);
            let n = first_held - seg.next;
            let first = seg.next;
            self.declare_gap(seg, first, n).await?;
        }
        let index = s.index;
        seg.held.insert(index, s);
        self.flush(seg).await?;
        if seg.resend_last.is_some_and(|last| index >= last) {
            // The resent range has been through: ask again at once if anything is still
            // missing.
            seg.resend_last = None;
            seg.resend_quiet_until = None;
        }
        self.request_missing(seg).await
    }

    /// The device's END of this segment, with the count it swept.
    async fn on_end(&mut self, seg: &mut Seg, count: u32) -> Result<(), DeviceError> {
        if count < seg.count && seg.stale_ends > 0 {
            // The END of a sweep this driver stopped to restart it.
            seg.stale_ends -= 1;
            return Ok(());
        }
        if let Some((tag, _)) = seg.start_reply.take() {
            lock(&self.inner.pending).remove(&tag);
        }
        if count < seg.count && !self.inner.crc_active.load(Ordering::SeqCst) {
            // Without CRC a short count may be a damaged digit: check by sweeping again from
            // the first missing sample (bounded).
            return self.restart(seg, false).await;
        }
        if count < seg.count {
            // The device ended early: a STOP.
            self.flush(seg).await?;
            return Err(DeviceError::Stopped(format!(
                "segment {} ended after {count} of {} samples",
                seg.index, seg.count
            )));
        }
        seg.end = Some(count);
        if seg.next < seg.count {
            self.request_missing(seg).await?;
        }
        Ok(())
    }

    /// The segment has had the time its length and speed allow. Ask the device: still
    /// sweeping and still delivering (a throttled line) earns more time; otherwise stop it
    /// and sweep again from the first missing sample, as after a reset.
    async fn on_segment_deadline(
        &mut self,
        seg: &mut Seg,
        clocks: &mut Clocks,
    ) -> Result<(), DeviceError> {
        let (_, sweeping) = self.inner.status().await?;
        if sweeping && seg.next > clocks.next_at_check {
            clocks.next_at_check = seg.next;
        } else if !sweeping && seg.next >= seg.count {
            // All samples are in; only the END line was lost.
            seg.end.get_or_insert(seg.count);
            seg.forget_replies(&self.inner);
        } else {
            self.restart(seg, sweeping).await?;
            clocks.next_at_check = seg.next;
        }
        clocks.segment = Instant::now() + self.segment_budget(seg);
        clocks.idle = Instant::now() + self.inner.cfg.sweep_idle;
        Ok(())
    }

    /// Nothing for a while: is the device still sweeping? Four quiet checks in a row fail
    /// the sweep.
    async fn on_idle(&mut self, seg: &mut Seg, clocks: &mut Clocks) -> Result<(), DeviceError> {
        let idle = self.inner.cfg.sweep_idle;
        clocks.quiet_checks += 1;
        if clocks.quiet_checks > 4 {
            return Err(DeviceError::Timeout {
                verb: "SWEEP".into(),
                timeout_ms: (idle.as_millis() as u64) * 4,
                attempts: clocks.quiet_checks,
            });
        }
        let (_, sweeping) = self.inner.status().await?;
        if !sweeping {
            // Its END was lost: the count is known from the path.
            seg.end.get_or_insert(seg.count);
            if let Some((tag, _)) = seg.start_reply.take() {
                lock(&self.inner.pending).remove(&tag);
            }
            if seg.next < seg.count {
                self.request_missing(seg).await?;
            }
        }
        clocks.idle = Instant::now() + idle;
        Ok(())
    }
}
