//! goniod: the software beside a pgII gonio-photometer.
//!
//! The crate is split in two layers, and dependencies point one way only:
//!
//! * **core** (pure, no I/O, no async): [`bsdf`] holds geometry, conventions and every BSDF
//!   representation behind one [`bsdf::Bsdf`] interface; [`formats`] reads and writes pab-opto
//!   and LBNL XML text; [`fit`] turns samples into models; [`text`] says which free text
//!   (names, notes) may be stored and how stored text is shown on a terminal; [`rng`] holds the
//!   deterministic random numbers and content hashes every layer and the simulator share;
//!   [`sort`] the radix sort of (key, index) pairs that solid angles and sample sets use.
//! * **shell**: [`device`] (protocol, driver, transports), [`acquisition`] (plans and the run
//!   engine), [`store`] (SQLite through sqlx), [`jobs`] (workers), [`events`] (the event hub
//!   workers and the API publish to), [`clock`] (the wall clock timed fits are given) and
//!   [`api`] (axum). The shell wires the core to the world
//!   and holds no numerics.
//!
//! The core never imports the shell.

// Numeric kernels index several parallel arrays with one loop variable; iterator chains would
// hide the arithmetic without making it safer.
#![allow(clippy::needless_range_loop)]

pub mod bsdf;
pub mod fit;
pub mod formats;
pub mod rng;
pub mod sort;
pub mod text;

pub mod acquisition;
pub mod api;
pub mod backoff;
pub mod clock;
pub mod config;
pub mod device;
pub mod events;
pub mod jobs;
pub mod memory;
pub mod report;
pub mod store;

/// goniod's version, for provenance records.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
/// The git commit goniod was built from ("unknown" outside a checkout).
pub const GIT_HASH: &str = env!("GONIO_BUILD_GIT_HASH");
