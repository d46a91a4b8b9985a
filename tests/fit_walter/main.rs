//! The Walter fit: recovery, multi-start, objectives, stability, the reading path and the `goniod
//! fit walter` / `goniod stability` commands.
//!
//! One test binary for the area (linking one executable instead of one per file); each
//! module below was a test file of its own, and its tests keep their names under the module
//! (`cargo test --test fit_walter MODULE::`).

#[path = "../common/mod.rs"]
mod common;
#[path = "../fit_walter_support/mod.rs"]
mod fit_walter_support;

mod cli;
mod multistart;
mod objectives;
mod reading_path;
mod recovery;
mod stability;
mod stability_cli;
mod stability_study;
