//! Model comparison: `fit::compare` as a library, `goniod compare` / `score` on files, raw exports
//! and the daemon's compare job.
//!
//! One test binary for the area (linking one executable instead of one per file); each
//! module below was a test file of its own, and its tests keep their names under the module
//! (`cargo test --test compare MODULE::`).

#[path = "../common/mod.rs"]
mod common;
#[path = "../compare_support/mod.rs"]
mod compare_support;
#[path = "../raw_support/mod.rs"]
mod raw_support;

mod cli;
mod daemon;
mod library;
mod raw_commands;
mod raw_compare;
mod score_cli;
