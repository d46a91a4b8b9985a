//! One running sweep: segment after segment in order, the lamp checked at both ends, and a
//! segment started again after lost lines or a device reset.

use super::link::{Feed, Inner};
use super::lock;
use super::segment::Seg;
use crate::device::geometry::{AxisPositions, SamplePose};
use crate::device::goniometer::{
    DeviceError, DeviceEvent, RawSample, SweepEvent, SweepPath, SweepStream,
};
use crate::device::protocol::{Command, SampleFrame, SweepCmd};
use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::mpsc;
use tokio::time::{timeout, Instant};

/// Starts a sweep along `path`: one at a time, the head at the first segment's start, then a
/// task that runs it and feeds the stream.
pub(super) async fn start(inner: Arc<Inner>, path: SweepPath) -> Result<SweepStream, DeviceError> {
    validate_path(&path)?;
    let (feed_tx, feed_rx) = mpsc::channel(4096);
    // One sweep at a time. A sweep whose stream was just dropped ends at once but may
    // still be stopping the device: wait for it (bounded) rather than have its STOP cut
    // this sweep's first move, or call this one a second sweep.
    let free_by = Instant::now() + (2 + inner.cfg.retries) * inner.quick();
    let mut feed_tx = Some(feed_tx);
    loop {
        {
            let mut f = lock(&inner.sweep_feed);
            if f.is_none() {
                *f = feed_tx.take();
                break;
            }
        }
        if Instant::now() >= free_by {
            return Err(DeviceError::Invalid("a sweep is already running".into()));
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // Put the sample in place and the head at the first segment's start.
    let first = AxisPositions {
        sample: path.sample,
        detector: path.segments[0].from,
    };
    let lamp_start = match async {
        // The engine has usually put the head there already: a second MOVE would
        // cost a round trip and a settle per segment for nothing.
        if *lock(&inner.positions) != first {
            inner.move_to(first).await?;
        }
        inner.lamp().await
    }
    .await
    {
        Ok(l) => l.current_a,
        Err(e) => {
            *lock(&inner.sweep_feed) = None;
            return Err(e);
        }
    };
    let total: u64 = path
        .segments
        .iter()
        .map(|s| s.sample_count(path.rate_hz) as u64)
        .sum();
    let seq_origin = inner.next_seq.fetch_add(total, Ordering::SeqCst);
    let (out_tx, out_rx) = mpsc::channel(1024);
    tokio::spawn(async move {
        let mut run = SweepRun {
            inner: Arc::clone(&inner),
            path,
            feed: feed_rx,
            out: out_tx.clone(),
            delivered: 0,
            seq_origin,
        };
        let result = run.run(lamp_start).await;
        match result {
            Err(_) if out_tx.is_closed() => {
                // Nobody listens any more: do not leave the head sweeping. The slot is
                // freed after the STOP, so it cannot cut the next sweep's moves.
                let q = inner.quick();
                let _ = inner.request(Command::Stop, q).await;
                *lock(&inner.sweep_feed) = None;
            }
            Err(e) => {
                *lock(&inner.sweep_feed) = None;
                let _ = out_tx.send(Err(e)).await;
            }
            Ok(()) => *lock(&inner.sweep_feed) = None,
        }
    });
    Ok(SweepStream::new(out_rx))
}

fn validate_path(p: &SweepPath) -> Result<(), DeviceError> {
    if p.segments.is_empty() {
        return Err(DeviceError::Invalid("sweep path has no segments".into()));
    }
    if !(p.rate_hz.is_finite() && p.rate_hz > 0.0) {
        return Err(DeviceError::Invalid(format!("sweep rate {} Hz", p.rate_hz)));
    }
    for (k, s) in p.segments.iter().enumerate() {
        let ok = [
            s.from.theta,
            s.from.phi,
            s.to.theta,
            s.to.phi,
            s.speed_deg_s,
        ]
        .iter()
        .all(|v| v.is_finite())
            && s.speed_deg_s > 0.0;
        if !ok {
            return Err(DeviceError::Invalid(format!(
                "segment {k}: non-finite position or non-positive speed"
            )));
        }
    }
    Ok(())
}

/// One running sweep: ordering, gap recovery, reset recovery.
pub(super) struct SweepRun {
    pub(super) inner: Arc<Inner>,
    pub(super) path: SweepPath,
    pub(super) feed: mpsc::Receiver<Feed>,
    pub(super) out: mpsc::Sender<Result<SweepEvent, DeviceError>>,
    pub(super) delivered: u64,
    /// Wire sequence number of the sweep's first sample; the stream counts from 0.
    pub(super) seq_origin: u64,
}

impl SweepRun {
    pub(super) async fn emit(&mut self, e: SweepEvent) -> Result<(), DeviceError> {
        self.out
            .send(Ok(e))
            .await
            .map_err(|_| DeviceError::Stopped("sweep stream dropped".into()))
    }

    pub(super) fn to_raw(&self, f: &SampleFrame) -> RawSample {
        let det = f.detector();
        let pose: SamplePose = self.path.sample;
        RawSample {
            seq: f.seq - self.seq_origin,
            segment: f.segment,
            index: f.index,
            time_s: f.time_us as f64 / 1e6,
            detector: det,
            outgoing: pose.to_sample(det.lab_dir()).angles(),
            signal: f.counts(),
            range: f.range,
            status: f.status,
        }
    }

    pub(super) async fn start_segment(&self, seg: &mut Seg) -> Result<(), DeviceError> {
        let s = self.path.segments[seg.index as usize];
        let cmd = Command::Sweep(SweepCmd {
            plan: self.path.plan,
            segment: seg.index,
            path: s,
            rate_hz: self.path.rate_hz,
            start: seg.next,
            seq0: seg.seq_base + seg.next as u64,
        });
        let (tag, rx) = self.inner.send(&cmd).await?;
        seg.start_reply = Some((tag, rx));
        Ok(())
    }

    pub(super) async fn run(&mut self, lamp_start: f64) -> Result<(), DeviceError> {
        let mut seq_base = self.seq_origin;
        for k in 0..self.path.segments.len() {
            let count = self.path.segments[k].sample_count(self.path.rate_hz);
            let mut seg = Seg {
                index: k as u32,
                count,
                next: 0,
                seq_base,
                held: BTreeMap::new(),
                end: None,
                resend: None,
                resend_quiet_until: None,
                resend_last: None,
                start_reply: None,
                restarts: 0,
                restarted_at: 0,
                stale_ends: 0,
            };
            let r = self.run_segment(&mut seg).await;
            seg.forget_replies(&self.inner);
            r?;
            seq_base += count as u64;
        }
        let lamp_end = self.inner.lamp().await?.current_a;
        if lamp_start > 0.0 && ((lamp_end - lamp_start) / lamp_start).abs() > 0.01 {
            self.inner.event(DeviceEvent::LampDrift {
                start_a: lamp_start,
                end_a: lamp_end,
            });
        }
        let samples = self.delivered;
        self.emit(SweepEvent::End {
            samples,
            lamp_start_a: lamp_start,
            lamp_end_a: lamp_end,
        })
        .await
    }

    /// Delivers held samples in order; returns when the next one is missing.
    pub(super) async fn flush(&mut self, seg: &mut Seg) -> Result<(), DeviceError> {
        while let Some(f) = seg.held.remove(&seg.next) {
            let raw = self.to_raw(&f);
            self.emit(SweepEvent::Sample(raw)).await?;
            self.delivered += 1;
            seg.next += 1;
        }
        Ok(())
    }

    /// Asks for every sample missing between `seg.next` and the last held one (or the segment
    /// end once the device has finished it), in one request: held samples inside the range come
    /// again and are dropped as duplicates, which costs bytes but never a round trip per gap.
    pub(super) async fn request_missing(&mut self, seg: &mut Seg) -> Result<(), DeviceError> {
        let upto = if seg.end.is_some() {
            seg.count
        } else {
            seg.held.keys().next_back().copied().unwrap_or(seg.next)
        };
        if seg.resend.is_some() || upto <= seg.next {
            return Ok(());
        }
        if seg.resend_quiet_until.is_some_and(|t| Instant::now() < t) {
            return Ok(());
        }
        let count = (upto - seg.next).min(4096);
        let (tag, rx) = self
            .inner
            .send(&Command::Resend {
                seq: seg.seq_base + seg.next as u64,
                count,
            })
            .await?;
        let deadline = Instant::now() + self.inner.cfg.reply_timeout;
        seg.resend = Some((seg.next, count, tag, deadline, rx));
        Ok(())
    }

    pub(super) async fn declare_gap(
        &mut self,
        seg: &mut Seg,
        first: u32,
        count: u32,
    ) -> Result<(), DeviceError> {
        if seg.next == first {
            seg.next = first + count;
            self.emit(SweepEvent::Gap {
                segment: seg.index,
                first,
                count,
            })
            .await?;
        }
        self.flush(seg).await
    }

    /// How long the rest of a segment may take before the driver checks on it: the run-up
    /// move, the remaining samples at the sweep rate, 50 % margin, and two idle periods.
    pub(super) fn segment_budget(&self, seg: &Seg) -> Duration {
        let start = AxisPositions {
            sample: self.path.sample,
            detector: self.path.segments[seg.index as usize].from,
        };
        let here = *lock(&self.inner.positions);
        let run_up = self.inner.move_wait(here, start);
        let left = seg.count.saturating_sub(seg.next) as f64 / self.path.rate_hz;
        run_up + Duration::from_secs_f64(1.5 * left.clamp(0.0, 1e6)) + 2 * self.inner.cfg.sweep_idle
    }

    /// Stops the device and sweeps the segment again from the first sample not delivered
    /// (held later samples stay valid: each is a pure function of its index). The way out of
    /// a sweep that lost its lines beyond what `RESEND` recovers; bounded by `MAX_RESTARTS`.
    pub(super) async fn restart(
        &mut self,
        seg: &mut Seg,
        was_sweeping: bool,
    ) -> Result<(), DeviceError> {
        if seg.next > seg.restarted_at {
            seg.restarts = 0;
        }
        seg.restarted_at = seg.next;
        seg.restarts += 1;
        if seg.restarts > MAX_RESTARTS {
            return Err(DeviceError::Timeout {
                verb: "SWEEP".into(),
                timeout_ms: self.segment_budget(seg).as_millis() as u64,
                attempts: seg.restarts,
            });
        }
        seg.forget_replies(&self.inner);
        seg.resend_quiet_until = None;
        seg.resend_last = None;
        seg.end = None;
        let q = self.inner.quick();
        self.inner.request(Command::Stop, q).await?;
        if was_sweeping {
            // Its END (with a short count) is still to come: not the end of this segment.
            seg.stale_ends += 1;
        }
        let mut idle = false;
        for _ in 0..20 {
            if !self.inner.status().await?.1 {
                idle = true;
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        if !idle {
            return Err(DeviceError::Stopped(format!(
                "segment {}: the device keeps sweeping after STOP",
                seg.index
            )));
        }
        self.inner.event(DeviceEvent::Retried {
            verb: "SWEEP".into(),
            attempt: seg.restarts + 1,
        });
        let here = AxisPositions {
            sample: self.path.sample,
            detector: self.path.segments[seg.index as usize].from,
        };
        self.inner.move_to(here).await?;
        self.start_segment(seg).await
    }

    pub(super) async fn resume_after_reset(&mut self, seg: &mut Seg) -> Result<(), DeviceError> {
        let mut rx = self.inner.recovered.subscribe();
        let before = rx.borrow().0;
        let wait = self.inner.home_wait() + self.inner.quick() * 4;
        let ok = timeout(wait, async {
            loop {
                if rx.changed().await.is_err() {
                    return false;
                }
                let (g, ok) = *rx.borrow();
                if g > before {
                    return ok;
                }
            }
        })
        .await
        .unwrap_or(false);
        if !ok {
            return Err(DeviceError::ResetUnrecovered(format!(
                "during sweep segment {} at sample {}",
                seg.index, seg.next
            )));
        }
        // The reset lost the replay buffer and the sample pose; held samples stay valid
        // (each is a pure function of its index) and re-sent ones will be dropped as duplicates.
        seg.forget_replies(&self.inner);
        seg.resend_quiet_until = None;
        seg.resend_last = None;
        seg.stale_ends = 0;
        let here = AxisPositions {
            sample: self.path.sample,
            detector: self.path.segments[seg.index as usize].from,
        };
        self.inner.move_to(here).await?;
        let resumed_at = seg.next;
        self.emit(SweepEvent::Interrupted {
            segment: seg.index,
            resumed_at,
            reason: "device reset".into(),
        })
        .await?;
        self.start_segment(seg).await
    }
}

/// Restarts of one segment in a row without progress (see `SweepRun::restart`) before the
/// sweep fails.
pub(super) const MAX_RESTARTS: u32 = 3;
