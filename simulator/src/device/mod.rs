//! The simulated controller: state, one handler per verb, and the sweep generator.
//!
//! Requests arrive from the line reader ([`crate::server`]) on a channel and are handled one at
//! a time on the device thread; a sweep runs on its own thread so `STOP`, `STATUS?` and
//! `RESEND` are served while it streams. All output goes through one bounded channel to the
//! paced line writer: when it is full the sweep thread blocks, which is the device slowing the
//! head (back-pressure), announced once per segment with `! THROTTLE`. Nothing is dropped.
//!
//! This module holds the state, the dispatch and the one-line verbs (`STOP`, `LAMP?`,
//! `SHUTTER`, `RANGE`, `INT`, `CRC`); the others live by concern: [`query`] (`ID?`, `DET?`,
//! `STATUS?`), [`motion`] (`HOME`, `MOVE`), [`detector`] (`READ`) and [`sweep`] (`SWEEP`,
//! `RESEND`).

mod detector;
mod motion;
mod query;
mod sweep;

use crate::faults::FaultConfig;
use crate::instrument::{Instrument, InstrumentConfig};
use crate::material::Material;
use goniod::device::geometry::{AxisPositions, DetectorPos, SamplePose};
use goniod::device::goniometer::{Kinematics, RangeMode, SampleStatus};
use goniod::device::protocol::{
    encode, sanitize_text, Command, ErrorCode, Event, Field, Frame, Outcome,
};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender};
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
    /// What the device clock (the `t` of `LAMP?`, the sample times) counts.
    pub clock: ClockMode,
    /// Line pacing in baud (10 bit times per byte); 0 disables pacing.
    pub baud: u32,
    /// Sweep output buffer, lines. When full the sweep slows.
    pub buffer_lines: usize,
    /// Samples kept for `RESEND`.
    pub replay_samples: usize,
    pub instrument: InstrumentConfig,
    pub kinematics: Kinematics,
    pub faults: FaultConfig,
    /// Appends the verb of every request received to this file, one per line: a record of
    /// what reached the instrument (for tests that must prove nothing moved).
    pub command_log: Option<std::path::PathBuf>,
}

/// What the simulated device clock counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ClockMode {
    /// Time since power-up at `speed` times real time, as an instrument's clock runs.
    #[default]
    Real,
    /// Only the time the device spends working (homing, moves with settling, run-ups,
    /// sampling at the DAQ period), not the time it waits for the host's next request. A
    /// run's device time is then a function of what it was asked to do, whatever the load on
    /// the host: for tests that compare a plan's duration with a run. Fault timings (lamp
    /// drift and excursion, link outage) keep the real clock.
    Busy,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            seed: 1,
            speed: 1.0,
            clock: ClockMode::Real,
            baud: 0,
            buffer_lines: 256,
            replay_samples: 8192,
            instrument: InstrumentConfig::default(),
            // One home for the numbers: goniod plans offline with exactly these.
            kinematics: goniod::acquisition::kinematics::InstrumentModel::simulator().kinematics,
            faults: FaultConfig::default(),
            command_log: None,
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
    /// Device clock when the lamp excursion fault was triggered.
    excursion_t0: Mutex<Option<f64>>,
    /// Device clock when the link outage fault was triggered.
    outage_t0: Mutex<Option<f64>>,
    replay: Mutex<VecDeque<(u64, Vec<u8>)>>,
    out: SyncSender<Vec<u8>>,
    boot: Instant,
    /// Device seconds spent working ([`ClockMode::Busy`]).
    busy_s: Mutex<f64>,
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
            excursion_t0: Mutex::new(None),
            outage_t0: Mutex::new(None),
            replay: Mutex::new(VecDeque::new()),
            out,
            boot: Instant::now(),
            busy_s: Mutex::new(0.0),
        })
    }

    fn st(&self) -> MutexGuard<'_, State> {
        // A poisoned lock only means a thread panicked mid-update; the state is still usable.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Device clock, seconds, as the device reports it (see [`ClockMode`]).
    pub fn clock(&self) -> f64 {
        match self.cfg.clock {
            ClockMode::Real => self.real_clock(),
            ClockMode::Busy => *self.busy_s.lock().unwrap_or_else(|e| e.into_inner()),
        }
    }

    /// Seconds since power-up at the simulated speed.
    fn real_clock(&self) -> f64 {
        self.boot.elapsed().as_secs_f64() * self.cfg.speed
    }

    /// Counts `sim_s` device seconds of work on the busy clock.
    fn worked(&self, sim_s: f64) {
        if sim_s.is_finite() && sim_s > 0.0 {
            *self.busy_s.lock().unwrap_or_else(|e| e.into_inner()) += sim_s;
        }
    }

    /// Sets the busy clock (a sweep's sample slots).
    fn set_busy_clock(&self, t: f64) {
        *self.busy_s.lock().unwrap_or_else(|e| e.into_inner()) = t;
    }

    /// Lamp monitor current now (with the drift and excursion faults, if any).
    pub fn lamp_now(&self) -> f64 {
        let now = self.real_clock();
        let excursion = match (self.cfg.faults.lamp_excursion, self.excursion_started()) {
            (Some(e), Some(t0)) => e.offset(now - t0),
            _ => 0.0,
        };
        self.cfg.instrument.lamp_a
            * (1.0 + self.cfg.faults.lamp_drift_per_hour * now / 3600.0 + excursion)
    }

    fn excursion_started(&self) -> Option<f64> {
        *self.excursion_t0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Whether the link is down now (the outage fault): the server then neither delivers
    /// output nor hears input.
    pub fn link_down(&self) -> bool {
        let t0 = *self.outage_t0.lock().unwrap_or_else(|e| e.into_inner());
        match (self.cfg.faults.link_outage, t0) {
            (Some(o), Some(t0)) => self.real_clock() - t0 < o.duration_s,
            _ => false,
        }
    }

    /// Counts one sweep sample; starts the lamp excursion and the link outage when their
    /// sample counts are reached.
    fn count_sample(&self) {
        let n = self.samples_total.fetch_add(1, Ordering::SeqCst) + 1;
        if let Some(o) = self.cfg.faults.link_outage {
            if n >= o.after_samples {
                let now = self.real_clock();
                self.outage_t0
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .get_or_insert(now);
            }
        }
        if let Some(e) = self.cfg.faults.lamp_excursion {
            if n >= e.after_samples && self.excursion_started().is_none() {
                let now = self.real_clock();
                self.excursion_t0
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .get_or_insert(now);
            }
        }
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

    /// Works `sim_s` seconds of device time; false if a stop or reset cut it short (the busy
    /// clock then counts the part done).
    fn wait(&self, sim_s: f64, generation: u64) -> bool {
        let start = Instant::now();
        let end = start + Duration::from_secs_f64((sim_s / self.cfg.speed).max(0.0));
        loop {
            if self.stop.load(Ordering::SeqCst)
                || self.generation.load(Ordering::SeqCst) != generation
            {
                self.worked((start.elapsed().as_secs_f64() * self.cfg.speed).min(sim_s));
                return false;
            }
            let now = Instant::now();
            if now >= end {
                self.worked(sim_s);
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
