//! gonio-sim: a simulated pgII gonio-photometer speaking goniod's line protocol.
//!
//! It reuses only the core's BSDFs (`goniod::bsdf`), the protocol codec and axis geometry
//! (`goniod::device::{protocol, geometry}`) and the counter-based random numbers
//! (`goniod::rng`: every sample's noise is a pure function of its key), so the simulator and
//! the driver cannot disagree about the wire or the axes. As a library it also gives tests the
//! *true* BSDF of a preset
//! ([`material::preset`]) and what the instrument makes of it ([`instrument::Instrument::blurred`]).

pub mod device;
pub mod faults;
pub mod instrument;
pub mod material;
pub mod server;
