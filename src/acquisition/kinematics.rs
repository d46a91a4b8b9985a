//! The instrument model the planner works with: the device's own kinematics plus the few
//! detector facts that shape paths (ranges, the shadowed cone around the lamp).
//!
//! Plan durations and soft-limit checks come from here, before anything moves. The numbers are
//! the ones the device reports about itself (`Goniometer::kinematics`, `detector_info`), so an
//! estimate made from them matches what the hardware (or `gonio-sim`) will take: moves follow
//! the trapezoidal profile of [`crate::device::AxisLimits::move_time`], sweeps run at constant
//! head speed sampling at the DAQ rate.

use crate::device::{Axis, AxisLimits, DetectorInfo, Goniometer, Kinematics};
use serde::{Deserialize, Serialize};

/// Wall time the host spends per segment besides device round trips: measured as the
/// unexplained gap between consecutive peak rows in `tests/hil_acquisition.rs` (0.15-0.16
/// device s at simulator speed 20 on the 2-core CI machine, debug and release alike).
pub const HOST_SEGMENT_WALL_S: f64 = 0.008;

/// What the engine and the plan checker need to know about the instrument.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InstrumentModel {
    pub kinematics: Kinematics,
    /// Number of detector ranges (valid fixed indices are `0..ranges`).
    pub ranges: u8,
    /// Angular radius around the lamp direction where the head shadows the beam, degrees.
    pub shadow_deg: f64,
    /// Device time the engine's own commands cost per segment (lamp check, move and sweep
    /// requests, replies), seconds; measured by [`InstrumentModel::measure`].
    #[serde(default)]
    pub overhead_s: f64,
}

impl InstrumentModel {
    /// Published pgII-like figures (REFERENCE §6): ~3 m/s head speed on a ~0.5 m arm is
    /// ~340 deg/s, 1 kHz DAQ. Used when no device is connected (`plan check` offline).
    pub fn nominal() -> InstrumentModel {
        let axis = |axis, min, max, vmax, amax| AxisLimits {
            axis,
            min,
            max,
            vmax,
            amax,
        };
        InstrumentModel {
            kinematics: Kinematics {
                axes: vec![
                    axis(Axis::SampleTheta, 0.0, 180.0, 30.0, 60.0),
                    axis(Axis::SamplePhi, -360.0, 360.0, 30.0, 60.0),
                    axis(Axis::DetTheta, 0.0, 180.0, 340.0, 1000.0),
                    axis(Axis::DetPhi, -360.0, 360.0, 340.0, 1000.0),
                ],
                daq_rate_hz: 1000.0,
                settle_s: 0.05,
            },
            ranges: 8,
            shadow_deg: 2.0,
            overhead_s: 0.0,
        }
    }

    /// The model of a connected device.
    pub fn of_device(dev: &dyn Goniometer) -> InstrumentModel {
        InstrumentModel::from_parts(dev.kinematics(), &dev.detector_info())
    }

    /// Builds from what a device reports.
    pub fn from_parts(kinematics: Kinematics, det: &DetectorInfo) -> InstrumentModel {
        InstrumentModel {
            kinematics,
            ranges: det.gains.len().min(u8::MAX as usize) as u8,
            shadow_deg: det.shadow_deg,
            overhead_s: 0.0,
        }
    }

    /// The model of a connected device, with the per-segment command overhead measured on the
    /// device's own clock: the median spacing of consecutive lamp readings is one round trip,
    /// and a segment costs about three (lamp check, move, sweep) plus the commit.
    ///
    /// The host's own work per segment (committing the segment, reading the scan back,
    /// publishing progress, task scheduling) takes wall time, about [`HOST_SEGMENT_WALL_S`]; it
    /// is added in device seconds at the device clock's rate against the wall clock (1 for an
    /// instrument, the `--speed` of a simulator, where it is what shifts a plan's duration).
    pub async fn measure(dev: &dyn Goniometer) -> InstrumentModel {
        let mut m = InstrumentModel::of_device(dev);
        let mut times = Vec::new();
        let wall = std::time::Instant::now();
        for _ in 0..7 {
            match dev.lamp().await {
                Ok(l) => times.push(l.time_s),
                Err(_) => break,
            }
        }
        let wall_s = wall.elapsed().as_secs_f64();
        let mut d: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
        d.sort_by(f64::total_cmp);
        if let Some(&rtt) = d.get(d.len() / 2) {
            if rtt.is_finite() && rtt > 0.0 {
                m.overhead_s = 3.5 * rtt;
            }
        }
        if let (Some(first), Some(last)) = (times.first(), times.last()) {
            // The first reading was taken within the first round trip: the span of device
            // time over (nearly) the span of wall time.
            let rate = (last - first) / wall_s;
            if rate.is_finite() && rate > 0.0 && times.len() > 2 {
                m.overhead_s += HOST_SEGMENT_WALL_S * rate;
            }
        }
        m
    }

    /// Limits of one axis; a device that does not report an axis gets an unbounded,
    /// instantaneous one (it cannot then refuse or slow anything).
    pub fn axis(&self, axis: Axis) -> AxisLimits {
        self.kinematics.axis(axis).copied().unwrap_or(AxisLimits {
            axis,
            min: f64::NEG_INFINITY,
            max: f64::INFINITY,
            vmax: 0.0,
            amax: 0.0,
        })
    }

    /// DAQ rate, Hz (1 kHz if the device reports nonsense).
    pub fn daq_rate(&self) -> f64 {
        let r = self.kinematics.daq_rate_hz;
        if r.is_finite() && r > 0.0 {
            r
        } else {
            1000.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nominal_model_is_sane() {
        let m = InstrumentModel::nominal();
        assert_eq!(m.daq_rate(), 1000.0);
        assert!(m.axis(Axis::DetTheta).allows(179.0));
        assert!(!m.axis(Axis::SampleTheta).allows(-1.0));
        assert!(m.axis(Axis::DetPhi).move_time(360.0) > 1.0);
    }
}
