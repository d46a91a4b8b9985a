//! Interop with RADIANCE (pyradiance as the oracle; skipped without it, failing with
//! REQUIRE_RADIANCE=1): pab-opto, XML, tensor trees and the Walter model.
//!
//! One test binary for the area (linking one executable instead of one per file); each
//! module below was a test file of its own, and its tests keep their names under the module
//! (`cargo test --test interop MODULE::`).

#[path = "../common/mod.rs"]
mod common;
#[path = "../fit_walter_support/mod.rs"]
mod fit_walter_support;
#[path = "../interop_xml_support/mod.rs"]
mod interop_xml_support;

mod bench_ttree_sampling;
mod pabopto;
mod ttree;
mod ttree_sampling;
mod walter_fit;
mod walter_rcalc;
mod xml;
