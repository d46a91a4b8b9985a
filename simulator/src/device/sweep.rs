//! Streaming sweeps: `SWEEP` (validation and the generator thread) and `RESEND` (the replay
//! buffer).

use super::{f, ClockMode, Device};
use goniod::device::geometry::{Axis, DetectorPos, SamplePose};
use goniod::device::goniometer::{RangeMode, SampleStatus};
use goniod::device::protocol::{encode, ErrorCode, Event, Frame, SampleFrame, SweepCmd};
use std::sync::atomic::Ordering;
use std::sync::mpsc::TrySendError;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// What every sample of one sweep shares: the sample's pose, the range mode and the
/// shutter as the sweep starts, and the device clock once the head is at the start.
struct SweepStart {
    pose: SamplePose,
    fixed: Option<u8>,
    shutter: bool,
    clock0: f64,
}

impl Device {
    pub(super) fn start_sweep(self: &Arc<Self>, tag: u32, c: SweepCmd) {
        let det = self.cfg.kinematics.clone();
        let ends_ok = [c.path.from, c.path.to].iter().all(|d| {
            let mut p = self.st().positions;
            p.detector = *d;
            det.violation(p).is_none()
        });
        let count = c.path.sample_count(c.rate_hz);
        let err = if !(c.rate_hz > 0.0 && c.rate_hz <= self.cfg.instrument.daq_rate_hz) {
            Some((
                ErrorCode::BadArgument,
                "rate outside (0, daq rate]".to_string(),
            ))
        } else if c.path.speed_deg_s.is_nan() || c.path.speed_deg_s <= 0.0 {
            Some((ErrorCode::BadArgument, "v must be > 0".to_string()))
        } else if !self.speed_ok(&c) {
            Some((
                ErrorCode::BadArgument,
                "v exceeds an axis' vmax (LIMITS?)".to_string(),
            ))
        } else if !ends_ok {
            Some((
                ErrorCode::SoftLimit,
                "segment outside detector limits".to_string(),
            ))
        } else if c.start > count {
            Some((
                ErrorCode::BadArgument,
                format!("start {} > count {count}", c.start),
            ))
        } else {
            None
        };
        if let Some((code, text)) = err {
            return self.reply_err(tag, code, &text);
        }
        {
            let mut st = self.st();
            if !st.homed {
                drop(st);
                return self.reply_err(tag, ErrorCode::NotHomed, "home first");
            }
            if st.sweeping {
                drop(st);
                return self.reply_err(tag, ErrorCode::Busy, "sweep running");
            }
            st.sweeping = true;
        }
        self.stop.store(false, Ordering::SeqCst);
        let lamp = self.lamp_now();
        self.ok(tag, vec![f("n", count as f64), f("lamp", lamp)]);
        let dev = Arc::clone(self);
        std::thread::spawn(move || dev.sweep(c, count));
    }

    /// The device clock at the `k`th sample of a sweep that started sampling at device time
    /// `clock0`: now on the real clock; on the busy clock the sample's DAQ slot, to which the
    /// clock then moves (a host that reads slowly does not lengthen the device's work).
    fn sample_clock(&self, clock0: f64, k: u32, rate_hz: f64) -> f64 {
        match self.cfg.clock {
            ClockMode::Real => self.clock(),
            ClockMode::Busy => {
                let t = clock0 + k as f64 / rate_hz;
                self.set_busy_clock(t);
                t
            }
        }
    }

    /// Whether each detector axis' share of the sweep speed is within its `vmax`.
    pub(super) fn speed_ok(&self, c: &SweepCmd) -> bool {
        let len = c.path.length();
        if len == 0.0 {
            return true;
        }
        let k = &self.cfg.kinematics;
        let share = |ax: Axis, d: f64| {
            k.axis(ax)
                .is_none_or(|l| c.path.speed_deg_s * d.abs() / len <= l.vmax)
        };
        share(Axis::DetTheta, c.path.to.theta - c.path.from.theta)
            && share(Axis::DetPhi, c.path.to.phi - c.path.from.phi)
    }

    /// The sweep generator: one sample per DAQ period at positions fixed by the index.
    pub(super) fn sweep(&self, c: SweepCmd, count: u32) {
        let g = self.generation.load(Ordering::SeqCst);
        // One lock of the state for all three (a guard lives to the end of its statement).
        let at = {
            let st = self.st();
            SweepStart {
                pose: st.positions.sample,
                fixed: match st.range {
                    RangeMode::Auto => None,
                    RangeMode::Fixed(r) => Some(r),
                },
                shutter: st.shutter_open,
                clock0: 0.0,
            }
        };
        if !self.run_up(&c, g) {
            return self.end_sweep(c, c.start, g);
        }
        let at = SweepStart {
            clock0: self.clock(),
            ..at
        };
        let period = 1.0 / (c.rate_hz * self.cfg.speed);
        let t0 = Instant::now();
        let mut throttled = false;
        let mut idx = c.start;
        while idx < count {
            if self.stop.load(Ordering::SeqCst) || self.generation.load(Ordering::SeqCst) != g {
                break;
            }
            let due = t0 + Duration::from_secs_f64(period * (idx - c.start) as f64);
            let now = Instant::now();
            if due > now + Duration::from_millis(1) {
                std::thread::sleep(due - now);
            }
            if let Some(n) = self.cfg.faults.reset_after_samples {
                if self.samples_total.load(Ordering::SeqCst) >= n
                    && !self.reset_done.swap(true, Ordering::SeqCst)
                {
                    self.reset();
                    return;
                }
            }
            let frame = self.sample_frame(&c, &at, idx);
            if !self.emit(frame, &mut throttled) {
                return;
            }
            self.count_sample();
            idx += 1;
        }
        self.end_sweep(c, idx, g);
    }

    /// Run-up: moves the head to the segment start (samples are taken at constant speed).
    /// False if the sweep was cancelled meanwhile.
    fn run_up(&self, c: &SweepCmd, g: u64) -> bool {
        let from = self.st().positions;
        let mut here = from;
        here.detector = c.path.from;
        // A head already at the start needs no run-up and has nothing to settle.
        let run_up = if from == here {
            0.0
        } else {
            self.cfg.kinematics.move_time(from, here)
        };
        self.wait(run_up, g)
    }

    /// Sample `idx` of the sweep, evaluated at the quantised position the frame reports, so
    /// a reader can recompute the exact expected value.
    fn sample_frame(&self, c: &SweepCmd, at: &SweepStart, idx: u32) -> SampleFrame {
        let seed = self.cfg.seed;
        let p = c.path.position(idx, c.rate_hz);
        let dt = (p.theta * 1000.0).round() as i32;
        let dp = (p.phi * 1000.0).round() as i32;
        let q = DetectorPos {
            theta: dt as f64 / 1000.0,
            phi: dp as f64 / 1000.0,
        };
        let key = [seed, c.plan, c.segment as u64, idx as u64];
        let mut r = self.inst.reading(
            &self.material,
            at.pose,
            q,
            self.lamp_now(),
            at.shutter,
            at.fixed,
            1.0,
            &key,
        );
        if self.cfg.faults.spikes(seed, &key) {
            r.counts = self.cfg.instrument.full_scale;
            r.range = self.cfg.instrument.ranges.saturating_sub(1);
            r.status = SampleStatus::Saturated;
        }
        SampleFrame {
            seq: c.seq0 + (idx - c.start) as u64,
            segment: c.segment,
            index: idx,
            time_us: (self.sample_clock(at.clock0, idx - c.start, c.rate_hz) * 1e6) as u64,
            det_theta_mdeg: dt,
            det_phi_mdeg: dp,
            centicounts: (r.counts * 100.0).round().clamp(0.0, u32::MAX as f64) as u32,
            range: r.range,
            status: r.status,
        }
    }

    /// Sends a sample line, keeping it for `RESEND`. A full output buffer makes the head wait
    /// for the line (the sweep slows, announced once by a throttle event), never drops it.
    /// False once the host is gone.
    fn emit(&self, frame: SampleFrame, throttled: &mut bool) -> bool {
        let (seq, segment) = (frame.seq, frame.segment);
        let line = encode(&Frame::Sample(frame), self.crc()).into_bytes();
        {
            let mut rp = self.replay.lock().unwrap_or_else(|e| e.into_inner());
            rp.push_back((seq, line.clone()));
            while rp.len() > self.cfg.replay_samples {
                rp.pop_front();
            }
        }
        match self.out.try_send(line) {
            Ok(()) => true,
            Err(TrySendError::Full(line)) => {
                if self.out.send(line).is_err() {
                    return false;
                }
                if !*throttled {
                    *throttled = true;
                    self.send(&Frame::Event(Event::Throttle { segment }));
                }
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        }
    }

    pub(super) fn end_sweep(&self, c: SweepCmd, produced: u32, g: u64) {
        if self.generation.load(Ordering::SeqCst) != g {
            return;
        }
        {
            let mut st = self.st();
            st.sweeping = false;
            st.positions.detector = c.path.position(produced.saturating_sub(1), c.rate_hz);
        }
        self.send(&Frame::Event(Event::SweepEnd {
            plan: c.plan,
            segment: c.segment,
            count: produced,
        }));
    }

    pub(super) fn resend(&self, tag: u32, seq: u64, count: u32) {
        if count > 4096 {
            return self.reply_err(tag, ErrorCode::BadArgument, "count > 4096");
        }
        let lines: Option<Vec<Vec<u8>>> = {
            // Found by number, latest first, and only if the run is consecutive: a host that
            // reuses sequence numbers across sweeps must get `gone`, never another sweep's lines.
            let rp = self.replay.lock().unwrap_or_else(|e| e.into_inner());
            rp.iter().rposition(|(s, _)| *s == seq).and_then(|at| {
                let v: Vec<Vec<u8>> = rp
                    .iter()
                    .skip(at)
                    .take(count as usize)
                    .enumerate()
                    .take_while(|(k, (s, _))| *s == seq + *k as u64)
                    .map(|(_, (_, l))| l.clone())
                    .collect();
                (v.len() == count as usize).then_some(v)
            })
        };
        match lines {
            Some(lines) => {
                self.ok(tag, vec![f("n", count as f64)]);
                for l in lines {
                    let _ = self.out.send(l);
                }
            }
            None => self.reply_err(tag, ErrorCode::Gone, "samples not in replay buffer"),
        }
    }
}
