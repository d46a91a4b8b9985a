//! File formats: the pab-opto and XML readers under fuzzing, raw Mountain exports and their
//! calibration, `goniod import` / `export`, `goniod query` / `info`.
//!
//! One test binary for the area (linking one executable instead of one per file); each
//! module below was a test file of its own, and its tests keep their names under the module
//! (`cargo test --test formats MODULE::`).

#[path = "../common/mod.rs"]
mod common;
#[path = "../raw_support/mod.rs"]
mod raw_support;

mod cli_query;
mod import_export;
mod pabopto_fuzz;
mod pabopto_raw;
mod raw_calibration;
mod xml_fuzz;
