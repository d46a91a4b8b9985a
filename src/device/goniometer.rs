//! The `Goniometer` trait: what the acquisition engine programs against.
//!
//! The real pgII controller's protocol is not public (REFERENCE §6), so the engine never sees a
//! wire format: it sees this trait. [`crate::device::driver::Driver`] implements it over
//! goniod's own protocol (docs/protocol.md); a vendor adapter can implement it later.
//!
//! Methods return boxed futures so the trait is object safe (`Arc<dyn Goniometer>`). Every
//! method is bounded in time: it resolves with a value or a [`DeviceError`], never hangs.

use crate::bsdf::geom::{Angles, Dir};
use crate::device::geometry::{Axis, AxisPositions, DetectorPos, SamplePose};
use futures::future::BoxFuture;
use serde::{Deserialize, Serialize};
use tokio::sync::{broadcast, mpsc};

use std::fmt;

/// Error codes of a device's refusals and faults (on the wire, `ERR` replies and `FAULT`
/// events; `device::protocol` spells them).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ErrorCode {
    UnknownVerb,
    BadArgument,
    SoftLimit,
    NotHomed,
    Busy,
    LimitSwitch,
    Stall,
    OverRange,
    Checksum,
    LineTooLong,
    /// `RESEND` asked for samples no longer in the device's replay buffer.
    Gone,
}

impl ErrorCode {
    pub const ALL: [ErrorCode; 11] = [
        ErrorCode::UnknownVerb,
        ErrorCode::BadArgument,
        ErrorCode::SoftLimit,
        ErrorCode::NotHomed,
        ErrorCode::Busy,
        ErrorCode::LimitSwitch,
        ErrorCode::Stall,
        ErrorCode::OverRange,
        ErrorCode::Checksum,
        ErrorCode::LineTooLong,
        ErrorCode::Gone,
    ];

    /// Wire spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            ErrorCode::UnknownVerb => "unknown-verb",
            ErrorCode::BadArgument => "bad-argument",
            ErrorCode::SoftLimit => "soft-limit",
            ErrorCode::NotHomed => "not-homed",
            ErrorCode::Busy => "busy",
            ErrorCode::LimitSwitch => "limit-switch",
            ErrorCode::Stall => "stall",
            ErrorCode::OverRange => "over-range",
            ErrorCode::Checksum => "checksum",
            ErrorCode::LineTooLong => "line-too-long",
            ErrorCode::Gone => "gone",
        }
    }

    pub fn parse(s: &str) -> Option<ErrorCode> {
        ErrorCode::ALL.into_iter().find(|c| c.as_str() == s)
    }
}

impl fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Who the device says it is; recorded with every run for provenance.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct DeviceIdentity {
    pub vendor: String,
    pub model: String,
    pub serial: String,
    pub firmware: String,
    /// goniod protocol version the device speaks.
    pub protocol: u32,
}

/// Motion limits of one axis, as the device reports them (`LIMITS?`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AxisLimits {
    pub axis: Axis,
    /// Soft limits, degrees. A move outside them is refused with `ERR soft-limit`.
    pub min: f64,
    pub max: f64,
    /// Maximum speed, degrees per second.
    pub vmax: f64,
    /// Acceleration (and deceleration), degrees per second squared.
    pub amax: f64,
}

impl AxisLimits {
    /// Time in seconds for a point-to-point move of `distance` degrees with a trapezoidal (or
    /// triangular, when short) velocity profile. This is exactly the simulator's model.
    pub fn move_time(&self, distance: f64) -> f64 {
        let d = distance.abs();
        if d == 0.0 || self.vmax <= 0.0 || self.amax <= 0.0 {
            return 0.0;
        }
        let d_ramp = self.vmax * self.vmax / self.amax; // accelerate + decelerate
        if d <= d_ramp {
            2.0 * (d / self.amax).sqrt()
        } else {
            2.0 * self.vmax / self.amax + (d - d_ramp) / self.vmax
        }
    }

    /// True when `value` is within the soft limits.
    pub fn allows(&self, value: f64) -> bool {
        value >= self.min && value <= self.max
    }
}

/// Kinematics of the instrument: what plan durations are computed from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Kinematics {
    /// One entry per axis, in [`Axis::ALL`] order.
    pub axes: Vec<AxisLimits>,
    /// Detector sampling rate during sweeps, Hz.
    pub daq_rate_hz: f64,
    /// Settling time after every move, seconds.
    pub settle_s: f64,
}

impl Kinematics {
    /// Limits of one axis.
    pub fn axis(&self, axis: Axis) -> Option<&AxisLimits> {
        self.axes.iter().find(|a| a.axis == axis)
    }

    /// Duration of a move with all axes running at once (the slowest axis decides), plus the
    /// settling time; seconds.
    pub fn move_time(&self, from: AxisPositions, to: AxisPositions) -> f64 {
        let (a, b) = (from.to_array(), to.to_array());
        let t = Axis::ALL
            .iter()
            .filter_map(|&ax| {
                self.axis(ax)
                    .map(|l| l.move_time(b[ax.index()] - a[ax.index()]))
            })
            .fold(0.0, f64::max);
        t + self.settle_s
    }

    /// The first axis of `to` outside its soft limits, if any.
    pub fn violation(&self, to: AxisPositions) -> Option<Axis> {
        let v = to.to_array();
        Axis::ALL
            .into_iter()
            .find(|&ax| self.axis(ax).is_some_and(|l| !l.allows(v[ax.index()])))
    }
}

/// Detector range mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum RangeMode {
    /// The device picks the range per sample from the signal (it does not depend on history).
    Auto,
    /// A fixed range index; signals above full scale saturate.
    Fixed(u8),
}

/// What the calibration needs to turn raw counts into BSDF (docs/protocol.md §6, `DET?`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DetectorInfo {
    /// Amperes per count for each range index; index 0 is the most sensitive.
    pub gains: Vec<f64>,
    /// Counts at full scale; a sample at or above it is saturated.
    pub full_scale: f64,
    /// Solid angle of the detector aperture seen from the sample, sr.
    pub solid_angle_sr: f64,
    /// Detector responsivity relative to the lamp monitor: detector current per unit of
    /// monitor current for a flux equal to the whole incident beam.
    pub responsivity: f64,
    /// Relative noise (standard deviation / signal) of one sample at the DAQ rate.
    pub rel_noise: f64,
    /// Dark noise of one sample at the DAQ rate, counts (standard deviation).
    pub dark_sd: f64,
    /// Angular radius around the lamp direction where the head shadows the beam, degrees.
    pub shadow_deg: f64,
}

/// Everything the device reports about its state (`STATUS?`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DeviceStatus {
    pub positions: AxisPositions,
    pub homed: bool,
    /// The head is moving in a sweep. (`MOVE` and `HOME` resolve only when the motion is done,
    /// so point-to-point motion is never seen here.)
    pub moving: bool,
    pub shutter_open: bool,
    pub range: RangeMode,
    pub integration_ms: f64,
}

/// One detector reading (`READ`), raw.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Reading {
    /// Raw counts (dark offset included), averaged over the integration time.
    pub counts: f64,
    pub range: u8,
    pub status: SampleStatus,
    /// Device clock, seconds since power-up.
    pub time_s: f64,
}

/// A lamp monitor (reference detector) reading, amperes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LampReading {
    pub current_a: f64,
    pub time_s: f64,
}

/// Quality flag carried by every sample; a flagged sample is still delivered (never dropped).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum SampleStatus {
    Ok,
    /// At or above full scale in the highest (or fixed) range.
    Saturated,
    /// The head shadows the beam here; the value is dark signal only.
    Blind,
}

/// One straight segment of a sweep in detector axis space, travelled at constant speed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepSegment {
    pub from: DetectorPos,
    pub to: DetectorPos,
    /// Head speed along the segment, degrees per second (axis space).
    pub speed_deg_s: f64,
}

impl SweepSegment {
    /// Length in axis space, degrees.
    pub fn length(&self) -> f64 {
        (self.to.theta - self.from.theta).hypot(self.to.phi - self.from.phi)
    }

    /// Number of samples at `rate_hz`: one every `speed/rate` degrees, both ends included.
    /// Both sides compute the count from this one function.
    pub fn sample_count(&self, rate_hz: f64) -> u32 {
        let step = self.speed_deg_s / rate_hz;
        if step.is_nan() || step <= 0.0 || !step.is_finite() {
            return 1;
        }
        (self.length() / step + 1e-9)
            .floor()
            .min(u32::MAX as f64 - 1.0) as u32
            + 1
    }

    /// Detector position of sample `index` at `rate_hz`.
    pub fn position(&self, index: u32, rate_hz: f64) -> DetectorPos {
        let len = self.length();
        if len == 0.0 {
            return self.from;
        }
        let u = (index as f64 * self.speed_deg_s / rate_hz / len).min(1.0);
        DetectorPos {
            theta: self.from.theta + u * (self.to.theta - self.from.theta),
            phi: self.from.phi + u * (self.to.phi - self.from.phi),
        }
    }
}

/// A streaming sweep: the sample is fixed, the head travels the segments in order while the
/// detector samples at `rate_hz`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepPath {
    /// Plan identifier; with the segment and sample index it fixes every sample's value, so a
    /// resumed scan reproduces exactly.
    pub plan: u64,
    pub sample: SamplePose,
    pub segments: Vec<SweepSegment>,
    pub rate_hz: f64,
}

/// One raw sample from a sweep.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RawSample {
    /// Sequence number within the whole sweep, from 0, without gaps in a complete sweep.
    pub seq: u64,
    pub segment: u32,
    /// Index within the segment.
    pub index: u32,
    /// Device clock, seconds.
    pub time_s: f64,
    /// Head position (lab frame axes).
    pub detector: DetectorPos,
    /// The same direction in the sample's RADIANCE frame.
    pub outgoing: Angles,
    /// Raw counts (dark offset included).
    pub signal: f64,
    pub range: u8,
    pub status: SampleStatus,
}

impl RawSample {
    /// The outgoing direction as a vector.
    pub fn outgoing_dir(&self) -> Dir {
        self.outgoing.dir()
    }
}

/// What a sweep stream yields besides samples.
#[derive(Clone, Debug, PartialEq)]
pub enum SweepEvent {
    Sample(RawSample),
    /// Samples `first..first + count` of `segment` never arrived (a visible gap, not a silent
    /// loss); the driver already tried to have them resent.
    Gap {
        segment: u32,
        first: u32,
        count: u32,
    },
    /// The device reset during the sweep; the driver re-identified, re-homed and resumed the
    /// segment at `resumed_at` (samples before it were already delivered).
    Interrupted {
        segment: u32,
        resumed_at: u32,
        reason: String,
    },
    /// A segment finished; `count` is the device's own count for it.
    SegmentEnd {
        segment: u32,
        count: u32,
    },
    /// The sweep finished. `samples` counts samples delivered; lamp readings bracket the sweep
    /// so the engine can detect drift.
    End {
        samples: u64,
        lamp_start_a: f64,
        lamp_end_a: f64,
    },
}

/// A running sweep. Dropping it makes the driver send `STOP` at the next sample it would deliver.
pub struct SweepStream {
    rx: mpsc::Receiver<Result<SweepEvent, DeviceError>>,
}

impl SweepStream {
    /// Wraps a channel fed by a driver.
    pub fn new(rx: mpsc::Receiver<Result<SweepEvent, DeviceError>>) -> SweepStream {
        SweepStream { rx }
    }

    /// The next event; `None` after `End` or after an error. Every wait inside is bounded by
    /// the driver's timeouts, so this never hangs on a silent device.
    pub async fn next(&mut self) -> Option<Result<SweepEvent, DeviceError>> {
        self.rx.recv().await
    }
}

/// Unsolicited things the device or the driver reports.
#[derive(Clone, Debug, PartialEq)]
pub enum DeviceEvent {
    MoveDone(AxisPositions),
    LimitHit(Axis),
    Fault {
        code: ErrorCode,
        text: String,
    },
    /// The device rebooted. `recovered` tells whether re-identify and re-home succeeded.
    Reset {
        recovered: bool,
    },
    /// A line failed to decode (bad checksum, garbled); it was discarded.
    BadLine(String),
    /// A reply came too late for its request and was dropped.
    StaleReply {
        tag: u32,
    },
    /// A request was retried after a timeout.
    Retried {
        verb: String,
        attempt: u32,
    },
    /// Lamp monitor changed by more than 1% over a sweep.
    LampDrift {
        start_a: f64,
        end_a: f64,
    },
    /// The device's sweep buffer filled and it slowed the sweep.
    Throttled {
        segment: u32,
    },
}

/// Everything that can go wrong talking to a goniometer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DeviceError {
    #[error("transport: {0}")]
    Transport(String),
    #[error("{verb}: no reply within {timeout_ms} ms (after {attempts} attempts)")]
    Timeout {
        verb: String,
        timeout_ms: u64,
        attempts: u32,
    },
    #[error("{verb}: device error {code}: {text}")]
    Device {
        verb: String,
        code: ErrorCode,
        text: String,
    },
    #[error("{verb}: malformed reply: {detail}")]
    BadReply { verb: String, detail: String },
    #[error("device reset and could not be recovered: {0}")]
    ResetUnrecovered(String),
    #[error("connection closed")]
    Closed,
    #[error("stopped: {0}")]
    Stopped(String),
    #[error("invalid request: {0}")]
    Invalid(String),
}

impl DeviceError {
    /// The device error code, if the device refused the request.
    pub fn code(&self) -> Option<ErrorCode> {
        match self {
            DeviceError::Device { code, .. } => Some(*code),
            _ => None,
        }
    }
}

/// A pgII-like goniometer.
pub trait Goniometer: Send + Sync {
    /// The identity read at connect (and after each reset). Cached: no device round trip.
    fn identity(&self) -> DeviceIdentity;

    /// Axis soft limits, speeds, accelerations and the DAQ rate, read from the device at
    /// connect (`LIMITS?`). Plan durations computed from them match the device's own timing.
    fn kinematics(&self) -> Kinematics;

    /// Per-range gains, full scale, solid angle, responsivity and noise model (`DET?`): what
    /// calibration needs beside dark and lamp readings.
    fn detector_info(&self) -> DetectorInfo;

    /// Drives every axis to its reference switch. Required after power-up or a reset before
    /// any move; resolves when homing is finished.
    fn home(&self) -> BoxFuture<'_, Result<(), DeviceError>>;

    /// Absolute move of all four axes; resolves when the move is done and settled, with the
    /// read-back positions. Soft-limit violations are refused before any motion.
    fn move_to(&self, to: AxisPositions) -> BoxFuture<'_, Result<AxisPositions, DeviceError>>;

    /// Moves so the lamp is along `incident` and the detector along `outgoing` (sample frame,
    /// RADIANCE vectors), through [`AxisPositions::from_dirs`].
    fn move_to_dirs(
        &self,
        incident: Dir,
        outgoing: Dir,
    ) -> BoxFuture<'_, Result<AxisPositions, DeviceError>> {
        self.move_to(AxisPositions::from_dirs(incident, outgoing))
    }

    /// Positions and state.
    fn status(&self) -> BoxFuture<'_, Result<DeviceStatus, DeviceError>>;

    /// One lamp monitor reading.
    fn lamp(&self) -> BoxFuture<'_, Result<LampReading, DeviceError>>;

    /// Opens (`true`) or closes the shutter. With it closed, reads give dark signal.
    fn set_shutter(&self, open: bool) -> BoxFuture<'_, Result<(), DeviceError>>;

    /// Auto or fixed detector range.
    fn set_range(&self, mode: RangeMode) -> BoxFuture<'_, Result<(), DeviceError>>;

    /// Integration time of single reads, milliseconds (sweeps integrate one DAQ period).
    fn set_integration(&self, ms: f64) -> BoxFuture<'_, Result<(), DeviceError>>;

    /// One detector reading at the current position.
    fn read(&self) -> BoxFuture<'_, Result<Reading, DeviceError>>;

    /// Starts a streaming sweep. The stream yields every sample exactly once and in order,
    /// `Gap`s for samples that could not be recovered, `SegmentEnd` per segment and finally
    /// `End`, or an error.
    fn sweep(&self, path: SweepPath) -> BoxFuture<'_, Result<SweepStream, DeviceError>>;

    /// Stops any motion or sweep at once (a running sweep stream then ends with an error).
    fn stop(&self) -> BoxFuture<'_, Result<(), DeviceError>>;

    /// Subscribes to unsolicited events (move done, limit hit, fault, reset, ...).
    fn subscribe(&self) -> broadcast::Receiver<DeviceEvent>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trapezoid_and_triangle_move_times() {
        let l = AxisLimits {
            axis: Axis::DetTheta,
            min: 0.0,
            max: 180.0,
            vmax: 100.0,
            amax: 200.0,
        };
        // Ramp distance 50: 20 degrees is triangular, 2*sqrt(20/200).
        assert!((l.move_time(20.0) - 2.0 * 0.1f64.sqrt()).abs() < 1e-12);
        // 150 degrees: 1 s ramps + 100 deg cruise at 100 deg/s.
        assert!((l.move_time(-150.0) - 2.0).abs() < 1e-12);
        assert_eq!(l.move_time(0.0), 0.0);
    }

    #[test]
    fn segment_sampling_includes_both_ends() {
        let s = SweepSegment {
            from: DetectorPos {
                theta: 10.0,
                phi: 0.0,
            },
            to: DetectorPos {
                theta: 20.0,
                phi: 0.0,
            },
            speed_deg_s: 100.0,
        };
        assert_eq!(s.sample_count(1000.0), 101);
        let last = s.position(100, 1000.0);
        assert!((last.theta - 20.0).abs() < 1e-12);
    }
}
