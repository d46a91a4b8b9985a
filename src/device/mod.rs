//! device (shell layer): the pgII protocol, transports and the async driver.
//!
//! * [`goniometer`]: the [`Goniometer`] trait and its types, what the acquisition engine uses.
//! * [`protocol`]: the line codec shared with the simulator (pure, synchronous).
//! * [`geometry`]: axis positions ↔ RADIANCE vectors (pure), also shared with the simulator.

pub mod geometry;
pub mod goniometer;
pub mod protocol;

pub use geometry::{Axis, AxisPositions, DetectorPos, SamplePose};
pub use goniometer::{
    AxisLimits, DetectorInfo, DeviceError, DeviceEvent, DeviceIdentity, DeviceStatus, Goniometer,
    Kinematics, LampReading, RangeMode, RawSample, Reading, SampleStatus, SweepEvent, SweepPath,
    SweepSegment, SweepStream,
};
