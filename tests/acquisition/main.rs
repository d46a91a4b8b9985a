//! Acquisition: plans, the run engine and the driver against `gonio-sim` over a real pty, faults,
//! crash and resume, the line codec.
//!
//! One test binary for the area (linking one executable instead of one per file); each
//! module below was a test file of its own, and its tests keep their names under the module
//! (`cargo test --test acquisition MODULE::`).

#[path = "../common/mod.rs"]
mod common;
#[path = "../hil_support/mod.rs"]
mod hil_support;

mod control;
mod crash_resume;
mod hil_acquisition;
mod hil_driver_recovery;
mod hil_faults;
mod plan_check;
mod protocol_props;
mod pty_hil;
