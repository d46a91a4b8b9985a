//! Acquisition (shell layer): scan plans and the run engine.
//!
//! * [`plan`]: plans as serde data (JSON over the API, TOML from files);
//! * [`validate`]: field-level violations, checked before anything moves;
//! * [`path`]: the sweep segments a plan turns into;
//! * [`kinematics`]: soft limits and motion dynamics, for durations and limit checks;
//! * [`duration`]: the one duration model (plan check, queued and live ETA);
//! * [`check`]: the dry-run report `{points, duration_s, bytes, violations, warnings}`;
//! * [`calibration`]: raw counts to BSDF;
//! * [`peak`]: where the dense patch goes, from the stored coarse samples.

pub mod calibration;
pub mod check;
pub mod connect;
pub mod duration;
pub mod engine;
pub mod kinematics;
pub mod path;
pub mod peak;
pub mod plan;
pub mod state;
pub mod validate;
