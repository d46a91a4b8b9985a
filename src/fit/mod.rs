//! Fitting measured samples to models (core layer, pure).
//!
//! * [`clock`]: the clock a timed fit is given (the core never reads the wall clock).
//! * [`walter`]: the Walter et al. 2007 fit (variable projection, multi-start).
//! * [`ward`]: the data-driven route (lobes, incident mesh, mass transport).
//! * [`metrics`]: truth metrics shared by both routes.
//! * [`noise`]: the detector noise model estimated from the data (floor + relative term).
//! * [`stability`]: the stability study (repeated fits under controlled perturbations).

pub mod clock;
pub mod compare;
pub mod export;
pub mod metrics;
pub mod noise;
pub mod stability;
pub mod walter;
pub mod ward;
