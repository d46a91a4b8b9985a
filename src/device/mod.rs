//! device (shell layer): the pgII protocol, transports and the async driver.
//!
//! * [`goniometer`]: the [`Goniometer`] trait and its types, what the acquisition engine uses.
//! * [`protocol`]: the line codec shared with the simulator (pure, synchronous).
//! * [`geometry`]: axis positions ↔ RADIANCE vectors (pure), also shared with the simulator.
//! * [`replies`]: typed views of reply fields (pure).
//! * [`transport`]: serial, TCP and in-memory links.
//! * [`driver`]: [`Driver`], the async implementation of [`Goniometer`].
//! * [`supervised`]: a [`Goniometer`] that connects in the background and reconnects.

pub mod driver;
pub mod geometry;
pub mod goniometer;
pub mod protocol;
pub mod replies;
pub mod supervised;
pub mod transport;

pub use driver::{Driver, DriverConfig};
pub use geometry::{Axis, AxisPositions, DetectorPos, SamplePose};
pub use goniometer::{
    AxisLimits, DetectorInfo, DeviceError, DeviceEvent, DeviceIdentity, DeviceStatus, Goniometer,
    Kinematics, LampReading, RangeMode, RawSample, Reading, SampleStatus, SweepEvent, SweepPath,
    SweepSegment, SweepStream,
};
pub use transport::{MemoryTransport, SerialTransport, TcpTransport, Transport};
