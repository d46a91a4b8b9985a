//! The instrument model the planner works with: the device's own kinematics plus the few
//! detector facts that shape paths (ranges, the shadowed cone around the lamp).
//!
//! Plan durations ([`super::duration`]) and soft-limit checks come from here, before anything
//! moves. The numbers are the ones the device reports about itself (`Goniometer::kinematics`,
//! `detector_info`), which do not depend on timing, so an estimate made from them is the same
//! every time and matches what the hardware (or `gonio-sim`) will take: moves follow the
//! trapezoidal profile of [`crate::device::AxisLimits::move_time`], sweeps run at constant head
//! speed sampling at the DAQ rate.

use crate::device::{Axis, AxisLimits, DetectorInfo, Goniometer, Kinematics};
use serde::{Deserialize, Serialize};

/// What the engine and the plan checker need to know about the instrument.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InstrumentModel {
    pub kinematics: Kinematics,
    /// Number of detector ranges (valid fixed indices are `0..ranges`).
    pub ranges: u8,
    /// Angular radius around the lamp direction where the head shadows the beam, degrees.
    pub shadow_deg: f64,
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
        }
    }

    /// What gonio-sim reports about itself with its default configuration (`LIMITS?`, `DET?`):
    /// the model the daemon plans with when `[device] kind = "simulated"`, and so the one
    /// `goniod plan check` uses without a device. The simulator takes its default kinematics
    /// from here.
    pub fn simulator() -> InstrumentModel {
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
                    axis(Axis::DetTheta, 0.0, 180.0, 170.0, 400.0),
                    axis(Axis::DetPhi, -360.0, 360.0, 90.0, 200.0),
                ],
                daq_rate_hz: 1000.0,
                settle_s: 0.05,
            },
            ranges: 8,
            shadow_deg: 3.0,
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
        }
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
