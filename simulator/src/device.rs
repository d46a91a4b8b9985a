//! The simulated controller: state, one handler per verb, and the sweep generator.
//!
//! Requests arrive from the line reader ([`crate::server`]) on a channel and are handled one at
//! a time on the device thread; a sweep runs on its own thread so `STOP`, `STATUS?` and
//! `RESEND` are served while it streams. All output goes through one bounded channel to the
//! paced line writer: when it is full the sweep thread blocks, which is the device slowing the
//! head (back-pressure), announced once per segment with `! THROTTLE`. Nothing is dropped.

use crate::faults::FaultConfig;
use crate::instrument::{Instrument, InstrumentConfig};
use crate::material::Material;
use goniod::device::geometry::{Axis, AxisPositions, DetectorPos, SamplePose};
use goniod::device::goniometer::{AxisLimits, Kinematics, RangeMode, SampleStatus};
use goniod::device::protocol::{
    encode, sanitize_text, Command, ErrorCode, Event, Field, Frame, Outcome, SampleFrame, SweepCmd,
    PROTOCOL_VERSION,
};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Everything configurable about the simulator (`gonio-sim --config FILE`, flags override).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Seed of every random decision (noise, faults).
    pub seed: u64,
    /// Simulated clock speed relative to real time (motion, DAQ), e.g. 1000.
    pub speed: f64,
    /// Line pacing in baud (10 bit times per byte); 0 disables pacing.
    pub baud: u32,
    /// Sweep output buffer, lines. When full the sweep slows.
    pub buffer_lines: usize,
    /// Samples kept for `RESEND`.
    pub replay_samples: usize,
    pub instrument: InstrumentConfig,
    pub kinematics: Kinematics,
    pub faults: FaultConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        let ax = |axis, min, max, vmax, amax| AxisLimits {
            axis,
            min,
            max,
            vmax,
            amax,
        };
        SimConfig {
            seed: 1,
            speed: 1.0,
            baud: 0,
            buffer_lines: 256,
            replay_samples: 8192,
            instrument: InstrumentConfig::default(),
            kinematics: Kinematics {
                axes: vec![
                    ax(Axis::SampleTheta, 0.0, 180.0, 30.0, 60.0),
                    ax(Axis::SamplePhi, -360.0, 360.0, 30.0, 60.0),
                    ax(Axis::DetTheta, 0.0, 180.0, 170.0, 400.0),
                    ax(Axis::DetPhi, -360.0, 360.0, 90.0, 200.0),
                ],
                daq_rate_hz: 1000.0,
                settle_s: 0.05,
            },
            faults: FaultConfig::default(),
        }
    }
}

/// Where every axis goes on `HOME`.
pub const HOME: AxisPositions = AxisPositions {
    sample: SamplePose {
        theta: 0.0,
        phi: 0.0,
    },
    detector: DetectorPos {
        theta: 90.0,
        phi: 0.0,
    },
};

struct State {
    homed: bool,
    positions: AxisPositions,
    shutter_open: bool,
    range: RangeMode,
    integration_ms: f64,
    sweeping: bool,
    moves: u64,
    reads: u64,
    replies: u64,
}

/// The simulated controller, shared by the device thread and the sweep thread.
pub struct Device {
    cfg: SimConfig,
    material: Material,
    inst: Instrument,
    state: Mutex<State>,
    stop: AtomicBool,
    crc: AtomicBool,
    /// Bumped by every reset: a sweep of an older generation stops at once.
    generation: AtomicU64,
    samples_total: AtomicU64,
    reset_done: AtomicBool,
    replay: Mutex<VecDeque<(u64, Vec<u8>)>>,
    out: SyncSender<Vec<u8>>,
    boot: Instant,
}

impl Device {
    /// A powered-up device writing its output lines to `out`.
    pub fn new(cfg: SimConfig, material: Material, out: SyncSender<Vec<u8>>) -> Arc<Device> {
        let inst = Instrument::new(cfg.instrument.clone());
        Arc::new(Device {
            cfg,
            material,
            inst,
            state: Mutex::new(State {
                homed: false,
                positions: HOME,
                shutter_open: false,
                range: RangeMode::Auto,
                integration_ms: 10.0,
                sweeping: false,
                moves: 0,
                reads: 0,
                replies: 0,
            }),
            stop: AtomicBool::new(false),
            crc: AtomicBool::new(false),
            generation: AtomicU64::new(0),
            samples_total: AtomicU64::new(0),
            reset_done: AtomicBool::new(false),
            replay: Mutex::new(VecDeque::new()),
            out,
            boot: Instant::now(),
        })
    }

    fn st(&self) -> MutexGuard<'_, State> {
        // A poisoned lock only means a thread panicked mid-update; the state is still usable.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Device clock, seconds since power-up, at the simulated speed.
    pub fn clock(&self) -> f64 {
        self.boot.elapsed().as_secs_f64() * self.cfg.speed
    }

    /// Lamp monitor current now (with the drift fault, if any).
    pub fn lamp_now(&self) -> f64 {
        self.cfg.instrument.lamp_a
            * (1.0 + self.cfg.faults.lamp_drift_per_hour * self.clock() / 3600.0)
    }

    /// Whether CRC suffixes are on.
    pub fn crc(&self) -> bool {
        self.crc.load(Ordering::SeqCst)
    }

    /// Queues one frame for the writer (blocking when the buffer is full).
    pub fn send(&self, f: &Frame) {
        let _ = self.out.send(encode(f, self.crc()).into_bytes());
    }

    /// Asks a running move or sweep to stop (called by the reader as soon as `STOP` arrives).
    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }

    /// Replies to tag 0 when a line could not be decoded.
    pub fn reply_err(&self, tag: u32, code: ErrorCode, text: &str) {
        self.reply(
            tag,
            Outcome::Err {
                code,
                text: sanitize_text(text),
            },
        );
    }

    fn reply(&self, tag: u32, outcome: Outcome) {
        let n = {
            let mut s = self.st();
            s.replies += 1;
            s.replies
        };
        if self.cfg.faults.delays(self.cfg.seed, n) {
            std::thread::sleep(Duration::from_millis(self.cfg.faults.delay_ms));
        }
        self.send(&Frame::Reply { tag, outcome });
    }

    fn ok(&self, tag: u32, fields: Vec<Field>) {
        self.reply(tag, Outcome::Ok(fields));
    }

    /// Sleeps `sim_s` seconds of device time; false if a stop or reset cut it short.
    fn wait(&self, sim_s: f64, generation: u64) -> bool {
        let end = Instant::now() + Duration::from_secs_f64((sim_s / self.cfg.speed).max(0.0));
        loop {
            if self.stop.load(Ordering::SeqCst)
                || self.generation.load(Ordering::SeqCst) != generation
            {
                return false;
            }
            let now = Instant::now();
            if now >= end {
                return true;
            }
            std::thread::sleep((end - now).min(Duration::from_millis(5)));
        }
    }

    /// The device thread: handles requests in order until the channel closes.
    pub fn run(self: &Arc<Self>, rx: Receiver<(u32, Command)>) {
        self.send(&Frame::Event(Event::Reset));
        while let Ok((tag, cmd)) = rx.recv() {
            self.handle(tag, cmd);
        }
    }

    fn handle(self: &Arc<Self>, tag: u32, cmd: Command) {
        if !matches!(cmd, Command::Stop | Command::Sweep(_)) {
            self.stop.store(false, Ordering::SeqCst);
        }
        match cmd {
            Command::Identify => self.ok(tag, self.identity_fields()),
            Command::Limits => self.ok(tag, limits_fields(&self.cfg.kinematics)),
            Command::Detector => self.ok(tag, self.detector_fields()),
            Command::Status => self.ok(tag, self.status_fields()),
            Command::Home => self.home(tag),
            Command::Move(p) => self.move_to(tag, p),
            Command::Stop => {
                self.stop.store(true, Ordering::SeqCst);
                self.ok(tag, vec![]);
            }
            Command::Lamp => {
                let fields = vec![f("a", self.lamp_now()), f("t", self.clock())];
                self.ok(tag, fields)
            }
            Command::Shutter(open) => {
                self.st().shutter_open = open;
                self.ok(tag, vec![]);
            }
            Command::Range(mode) => match mode {
                RangeMode::Fixed(r) if r >= self.cfg.instrument.ranges => self.reply_err(
                    tag,
                    ErrorCode::BadArgument,
                    &format!("range {r} > {}", self.cfg.instrument.ranges - 1),
                ),
                _ => {
                    self.st().range = mode;
                    self.ok(tag, vec![]);
                }
            },
            Command::Integration(ms) => {
                if (0.1..=10_000.0).contains(&ms) {
                    self.st().integration_ms = ms;
                    self.ok(tag, vec![]);
                } else {
                    self.reply_err(tag, ErrorCode::BadArgument, "ms outside [0.1, 10000]");
                }
            }
            Command::Read => self.read(tag),
            Command::Sweep(c) => self.start_sweep(tag, c),
            Command::Resend { seq, count } => self.resend(tag, seq, count),
            Command::Crc(on) => {
                self.crc.store(on, Ordering::SeqCst);
                self.ok(tag, vec![]);
            }
        }
    }

    fn identity_fields(&self) -> Vec<Field> {
        vec![
            s("vendor", "goniod-sim"),
            s("model", "pgII-sim"),
            s("serial", &format!("SIM-{}", self.cfg.seed)),
            s("fw", env!("CARGO_PKG_VERSION")),
            f("proto", PROTOCOL_VERSION as f64),
        ]
    }

    fn detector_fields(&self) -> Vec<Field> {
        let d = self.inst.detector_info();
        vec![
            s(
                "gains",
                &d.gains
                    .iter()
                    .map(|g| format!("{g:.9e}"))
                    .collect::<Vec<_>>()
                    .join(","),
            ),
            f("fs", d.full_scale),
            f("sa", d.solid_angle_sr),
            f("resp", d.responsivity),
            f("rel", d.rel_noise),
            f("dsd", d.dark_sd),
            f("shadow", d.shadow_deg),
        ]
    }

    fn status_fields(&self) -> Vec<Field> {
        let st = self.st();
        let mut v: Vec<Field> = Axis::ALL
            .iter()
            .zip(st.positions.to_array())
            .map(|(a, x)| f(a.code(), x))
            .collect();
        v.push(s("homed", if st.homed { "1" } else { "0" }));
        v.push(s("sweeping", if st.sweeping { "1" } else { "0" }));
        v.push(s(
            "shutter",
            if st.shutter_open { "open" } else { "closed" },
        ));
        v.push(s(
            "range",
            &match st.range {
                RangeMode::Auto => "auto".to_string(),
                RangeMode::Fixed(r) => r.to_string(),
            },
        ));
        v.push(f("int", st.integration_ms));
        v
    }

    fn home(&self, tag: u32) {
        if self.st().sweeping {
            return self.reply_err(tag, ErrorCode::Busy, "sweep running");
        }
        let from = self.st().positions;
        let g = self.generation.load(Ordering::SeqCst);
        // Travel to the reference switches, then a slow final approach of 1 s.
        let t = self.cfg.kinematics.move_time(from, HOME) + 1.0;
        if !self.wait(t, g) {
            return self.reply_err(tag, ErrorCode::Busy, "homing interrupted");
        }
        {
            let mut st = self.st();
            st.positions = HOME;
            st.homed = true;
        }
        self.ok(tag, vec![]);
    }

    fn move_to(&self, tag: u32, to: AxisPositions) {
        let (from, homed, sweeping, n) = {
            let mut st = self.st();
            st.moves += 1;
            (st.positions, st.homed, st.sweeping, st.moves)
        };
        if sweeping {
            return self.reply_err(tag, ErrorCode::Busy, "sweep running");
        }
        if !homed {
            return self.reply_err(tag, ErrorCode::NotHomed, "home first");
        }
        if let Some(ax) = self.cfg.kinematics.violation(to) {
            let l = self.cfg.kinematics.axis(ax);
            let (lo, hi) = l.map(|l| (l.min, l.max)).unwrap_or((0.0, 0.0));
            return self.reply_err(
                tag,
                ErrorCode::SoftLimit,
                &format!(
                    "{} {} outside [{lo}, {hi}]",
                    ax.code(),
                    to.to_array()[ax.index()]
                ),
            );
        }
        let g = self.generation.load(Ordering::SeqCst);
        let t = self.cfg.kinematics.move_time(from, to);
        let faults = &self.cfg.faults;
        if faults.stall_move == Some(n) || faults.limit_move == Some(n) {
            // Run half way, then fail where the motor stopped.
            self.wait(t / 2.0, g);
            let mut mid = from.to_array();
            let target = to.to_array();
            for k in 0..4 {
                mid[k] = 0.5 * (mid[k] + target[k]);
            }
            let stall = faults.stall_move == Some(n);
            {
                let mut st = self.st();
                st.positions = AxisPositions::from_array(mid);
                if !stall {
                    st.homed = false;
                }
            }
            return if stall {
                self.send(&Frame::Event(Event::Fault {
                    code: ErrorCode::Stall,
                    text: "dt motor stalled".into(),
                }));
                self.reply_err(tag, ErrorCode::Stall, &format!("dt stalled at {}", mid[2]))
            } else {
                self.send(&Frame::Event(Event::Limit(Axis::DetTheta)));
                self.reply_err(
                    tag,
                    ErrorCode::LimitSwitch,
                    &format!("dt limit switch at {}; home required", mid[2]),
                )
            };
        }
        let done = self.wait(t + self.cfg.kinematics.settle_s, g);
        if !done {
            return self.reply_err(tag, ErrorCode::Busy, "move interrupted");
        }
        self.st().positions = to;
        self.send(&Frame::Event(Event::MoveDone(to)));
        let fields = Axis::ALL
            .iter()
            .zip(to.to_array())
            .map(|(a, x)| f(a.code(), x))
            .collect();
        self.ok(tag, fields);
    }

    fn read(&self, tag: u32) {
        let (n, pos, shutter, range, int_ms) = {
            let mut st = self.st();
            st.reads += 1;
            (
                st.reads,
                st.positions,
                st.shutter_open,
                st.range,
                st.integration_ms,
            )
        };
        if self.cfg.faults.overrange_read == Some(n) {
            return self.reply_err(tag, ErrorCode::OverRange, "detector over range");
        }
        let g = self.generation.load(Ordering::SeqCst);
        if !self.wait(int_ms / 1000.0, g) {
            return self.reply_err(tag, ErrorCode::Busy, "read interrupted");
        }
        let fixed = match range {
            RangeMode::Auto => None,
            RangeMode::Fixed(r) => Some(r),
        };
        let daq_s = 1.0 / self.cfg.instrument.daq_rate_hz;
        let noise_scale = (daq_s / (int_ms / 1000.0)).sqrt();
        let r = self.inst.reading(
            &self.material,
            pos.sample,
            pos.detector,
            self.lamp_now(),
            shutter,
            fixed,
            noise_scale,
            &[self.cfg.seed, 0x5EAD, n],
        );
        let fields = vec![
            f("c", r.counts),
            f("r", r.range as f64),
            s("st", status_code(r.status)),
            f("t", self.clock()),
        ];
        self.ok(tag, fields);
    }

    fn start_sweep(self: &Arc<Self>, tag: u32, c: SweepCmd) {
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

    /// Whether each detector axis' share of the sweep speed is within its `vmax`.
    fn speed_ok(&self, c: &SweepCmd) -> bool {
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
    fn sweep(&self, c: SweepCmd, count: u32) {
        let g = self.generation.load(Ordering::SeqCst);
        let pose = self.st().positions.sample;
        let det_from = self.st().positions.detector;
        let seed = self.cfg.seed;
        let fixed = match self.st().range {
            RangeMode::Auto => None,
            RangeMode::Fixed(r) => Some(r),
        };
        let shutter = self.st().shutter_open;
        // Run-up: move the head to the segment start (samples are taken at constant speed).
        let mut here = self.st().positions;
        here.detector = c.path.from;
        let from = AxisPositions {
            sample: pose,
            detector: det_from,
        };
        if !self.wait(self.cfg.kinematics.move_time(from, here), g) {
            return self.end_sweep(c, c.start, g);
        }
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
            let p = c.path.position(idx, c.rate_hz);
            let dt = (p.theta * 1000.0).round() as i32;
            let dp = (p.phi * 1000.0).round() as i32;
            // Evaluate at the quantised position the frame reports, so a reader can recompute
            // the exact expected value.
            let q = DetectorPos {
                theta: dt as f64 / 1000.0,
                phi: dp as f64 / 1000.0,
            };
            let key = [seed, c.plan, c.segment as u64, idx as u64];
            let mut r = self.inst.reading(
                &self.material,
                pose,
                q,
                self.lamp_now(),
                shutter,
                fixed,
                1.0,
                &key,
            );
            if self.cfg.faults.spikes(seed, &key) {
                r.counts = self.cfg.instrument.full_scale;
                r.range = self.cfg.instrument.ranges.saturating_sub(1);
                r.status = SampleStatus::Saturated;
            }
            let seq = c.seq0 + (idx - c.start) as u64;
            let frame = SampleFrame {
                seq,
                segment: c.segment,
                index: idx,
                time_us: (self.clock() * 1e6) as u64,
                det_theta_mdeg: dt,
                det_phi_mdeg: dp,
                centicounts: (r.counts * 100.0).round().clamp(0.0, u32::MAX as f64) as u32,
                range: r.range,
                status: r.status,
            };
            let line = encode(&Frame::Sample(frame), self.crc()).into_bytes();
            {
                let mut rp = self.replay.lock().unwrap_or_else(|e| e.into_inner());
                rp.push_back((seq, line.clone()));
                while rp.len() > self.cfg.replay_samples {
                    rp.pop_front();
                }
            }
            match self.out.try_send(line) {
                Ok(()) => {}
                Err(TrySendError::Full(line)) => {
                    // Buffer full: the head waits for the line (the sweep slows), never drops.
                    if self.out.send(line).is_err() {
                        return;
                    }
                    if !throttled {
                        throttled = true;
                        self.send(&Frame::Event(Event::Throttle { segment: c.segment }));
                    }
                }
                Err(TrySendError::Disconnected(_)) => return,
            }
            self.samples_total.fetch_add(1, Ordering::SeqCst);
            idx += 1;
        }
        self.end_sweep(c, idx, g);
    }

    fn end_sweep(&self, c: SweepCmd, produced: u32, g: u64) {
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

    /// A power cycle: un-homed, CRC off, shutter closed, any sweep abandoned.
    fn reset(&self) {
        self.generation.fetch_add(1, Ordering::SeqCst);
        self.crc.store(false, Ordering::SeqCst);
        {
            let mut st = self.st();
            st.homed = false;
            st.sweeping = false;
            st.shutter_open = false;
            st.range = RangeMode::Auto;
        }
        self.replay
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clear();
        self.send(&Frame::Event(Event::Reset));
    }

    fn resend(&self, tag: u32, seq: u64, count: u32) {
        if count > 4096 {
            return self.reply_err(tag, ErrorCode::BadArgument, "count > 4096");
        }
        let lines: Option<Vec<Vec<u8>>> = {
            let rp = self.replay.lock().unwrap_or_else(|e| e.into_inner());
            let first = rp.front().map(|(s, _)| *s);
            match first {
                Some(first) if seq >= first => {
                    let off = (seq - first) as usize;
                    let v: Vec<Vec<u8>> = rp
                        .iter()
                        .skip(off)
                        .take(count as usize)
                        .map(|(_, l)| l.clone())
                        .collect();
                    (v.len() == count as usize).then_some(v)
                }
                _ => None,
            }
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

fn f(k: &str, v: f64) -> Field {
    (k.to_string(), format!("{v}"))
}

fn s(k: &str, v: &str) -> Field {
    (k.to_string(), goniod::device::protocol::sanitize_value(v))
}

fn status_code(st: SampleStatus) -> &'static str {
    match st {
        SampleStatus::Ok => "o",
        SampleStatus::Saturated => "s",
        SampleStatus::Blind => "b",
    }
}

/// `LIMITS?` reply: `st=min,max,vmax,amax` per axis, the DAQ rate and the settle time.
pub fn limits_fields(k: &Kinematics) -> Vec<Field> {
    let mut v: Vec<Field> = k
        .axes
        .iter()
        .map(|l| {
            (
                l.axis.code().to_string(),
                format!("{},{},{},{}", l.min, l.max, l.vmax, l.amax),
            )
        })
        .collect();
    v.push(f("rate", k.daq_rate_hz));
    v.push(f("settle", k.settle_s));
    v
}
