//! The Ward route: lobes, tails, tree cache, Klems output, stability, the transport solver and
//! `goniod fit ward`.
//!
//! One test binary for the area (linking one executable instead of one per file); each
//! module below was a test file of its own, and its tests keep their names under the module
//! (`cargo test --test fit_ward MODULE::`).

#[path = "../common/mod.rs"]
mod common;
#[path = "../interop_xml_support/mod.rs"]
mod interop_xml_support;

mod cache;
mod cli;
mod diffuse;
mod klems;
mod lobes;
mod stability;
mod tail;
mod transport_exact;
