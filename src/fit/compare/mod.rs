//! Speed against accuracy: every candidate representation of one measured data set,
//! with its compute time, peak memory, storage and error, so a lab can pick what a scene needs
//! (core layer, pure: data in, data out).
//!
//! * [`candidates`]: the candidate list and building each file from a fit;
//! * [`error`]: rel_rms / log_rms / hemi_err against truth (grid) or held-out samples;
//! * [`heldout`]: which data is held out (left-out directions, a random share of samples);
//! * [`noise`]: the measurement's own noise level, shown next to each held-out figure;
//! * [`quantize`]: a candidate's cell structure applied to a held-out model;
//! * [`estimate`]: a candidate's error at unmeasured scene directions;
//! * [`pareto`], [`choose`], [`scene`], [`suggest`]: the decision;
//! * [`map`]: the hemisphere map data behind the report's chart.
//!
//! [`compare`] fits each route once on all data (every resolution of the Ward route is sampled
//! from the same fit), builds every candidate, and scores it: against the true material when
//! one is given, and always against held-out measurements (the route refitted without them),
//! so the real-data path can be checked against truth on simulated scans.

pub mod candidates;
pub mod choose;
pub mod error;
pub mod estimate;
pub mod heldout;
pub mod map;
pub mod noise;
pub mod pareto;
pub mod quantize;
pub mod scene;
pub mod suggest;

mod run;

pub use run::compare;

use crate::bsdf::measured::IncidentSet;
use crate::bsdf::{Angles, Bsdf, Component, Dir};
use crate::fit::clock::Clock;
use crate::fit::walter::{self, FitOptions, WalterFit};
use crate::fit::ward::{self, WardModel, WardOptions};
use crate::formats::xml::Metadata;
use candidates::{CandidateSpec, Method};
use error::{ErrorKind, ErrorSummary, IncidentError};
use quantize::Quantized;
use serde::{Deserialize, Serialize};
use std::io::Write;
use thiserror::Error;

/// Measures the peak heap bytes of a piece of work. The core has no global state: the binary
/// passes a meter backed by its counting allocator (`goniod::memory`), tests pass [`NoMeter`].
pub trait Meter: Sync {
    /// Runs `f`; returns the peak bytes above the starting level, if known.
    fn measure(&self, f: &mut dyn FnMut()) -> Option<u64>;
}

/// A meter that measures nothing.
pub struct NoMeter;

impl Meter for NoMeter {
    fn measure(&self, f: &mut dyn FnMut()) -> Option<u64> {
        f();
        None
    }
}

/// Options of a comparison.
#[derive(Clone, Debug)]
pub struct CompareOptions {
    pub candidates: Vec<CandidateSpec>,
    pub walter: FitOptions,
    pub ward: WardOptions,
    /// Shirley-Chiu grid per hemisphere for truth errors.
    pub grid: usize,
    /// Directions left out, one fit each (at most [`heldout::MAX_LEFT_OUT`]).
    pub left_out: usize,
    /// Share of samples held out at random.
    pub sample_fraction: f64,
    pub seed: u64,
    /// Stratified points per side of each Klems patch.
    pub klems_strata: usize,
    /// Material name written into the XML files.
    pub name: String,
    /// Outgoing θ (degrees) above which samples are left out of every held-out figure.
    pub max_theta_out: f64,
    /// What the data's values are in (`1/sr` or `relative units`); labels the report and
    /// the model files.
    pub units: String,
}

impl Default for CompareOptions {
    fn default() -> Self {
        CompareOptions {
            candidates: CandidateSpec::all(),
            walter: FitOptions::default(),
            ward: WardOptions::default(),
            grid: 16,
            left_out: heldout::MAX_LEFT_OUT,
            sample_fraction: heldout::SAMPLE_FRACTION,
            seed: 1,
            klems_strata: 3,
            name: "goniod comparison".into(),
            max_theta_out: heldout::MAX_THETA_OUT_DEG,
            units: crate::formats::pabopto::calibration::ABSOLUTE_UNITS.into(),
        }
    }
}

/// Why no comparison could be made at all.
#[derive(Debug, Error)]
pub enum CompareError {
    #[error("no measured samples")]
    NoData,
    #[error("option {name}: {message}")]
    BadOption { name: &'static str, message: String },
    #[error("solid-angle weights: {0}")]
    Weights(String),
    #[error("every candidate failed: {0}")]
    AllFailed(String),
}

/// The measured data's own size (the seed's storage table starts with it).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MeasuredSize {
    pub sets: usize,
    pub samples: usize,
    pub incident: Vec<Angles>,
    pub components: Vec<String>,
    /// The sets written as pab-opto text (one file per set), bytes.
    pub pabopto_bytes: u64,
    pub pabopto_gzip_bytes: u64,
    /// goniod's stored segment BLOBs, when the data came from a scan.
    pub stored_blob_bytes: Option<u64>,
}

/// One candidate's row.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    pub label: String,
    pub method: Method,
    pub format: String,
    pub resolution: Option<u32>,
    /// Path of the model file, relative to the comparison's directory.
    pub file: String,
    /// The route's fit (shared by every candidate of that route), seconds.
    pub fit_seconds: f64,
    /// Building this candidate's file from the fit, seconds.
    pub output_seconds: f64,
    /// `fit_seconds + output_seconds`: the compute time of this candidate alone.
    pub seconds: f64,
    /// Peak heap bytes of the fit or of the output build, whichever is larger.
    pub peak_bytes: Option<u64>,
    pub bytes: u64,
    pub gzip_bytes: u64,
    /// The headline error: truth when known, else held-out.
    pub error: ErrorSummary,
    pub error_source: String,
    pub truth_error: Option<ErrorSummary>,
    pub heldout_error: Option<ErrorSummary>,
    /// Held-out error at the random samples only.
    pub heldout_samples_error: Option<ErrorSummary>,
    /// Held-out error at the left-out directions only.
    pub heldout_directions_error: Option<ErrorSummary>,
    /// Per incident direction and component: truth and held-out entries.
    pub per_incident: Vec<IncidentError>,
}

/// What was held out.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct HeldoutInfo {
    pub left_out: Vec<Angles>,
    pub sample_fraction: f64,
    pub seed: u64,
    /// Fits that could not be made on reduced data (and why).
    pub notes: Vec<String>,
    /// Outgoing θ limit of the held-out figures, degrees.
    #[serde(default = "default_max_theta_out")]
    pub max_theta_out: f64,
    /// Measured samples beyond that limit, left out of every held-out figure.
    #[serde(default)]
    pub beyond_limit: usize,
    /// The measurement's own noise level in the held-out metrics (what a perfect model would
    /// score; see [`noise`]): over every held-out figure, the random samples only and the
    /// left-out directions only. `None` where the noise could not be estimated.
    #[serde(default)]
    pub noise: Option<ErrorSummary>,
    #[serde(default)]
    pub noise_samples: Option<ErrorSummary>,
    #[serde(default)]
    pub noise_directions: Option<ErrorSummary>,
    /// The estimated noise model of each set (DSF units), in set order.
    #[serde(default)]
    pub noise_models: Vec<Option<noise::NoiseModel>>,
}

fn default_max_theta_out() -> f64 {
    heldout::MAX_THETA_OUT_DEG
}

fn default_units() -> String {
    crate::formats::pabopto::calibration::ABSOLUTE_UNITS.into()
}

/// A comparison: `candidates.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// Format version of this JSON.
    pub version: u32,
    pub material: Option<String>,
    /// The true material, when one was given (preset name or file).
    pub truth: Option<String>,
    /// `truth` or `heldout`: where each candidate's headline `error` comes from.
    pub error_source: String,
    pub measured: MeasuredSize,
    /// What every value and error in the comparison is in: `1/sr`, or `relative units` for
    /// raw detector values kept uncalibrated on purpose.
    #[serde(default = "default_units")]
    pub units: String,
    pub heldout: HeldoutInfo,
    pub candidates: Vec<Candidate>,
    /// Candidates that could not be built, with the reason.
    pub failed: Vec<(String, String)>,
    /// Labels on the Pareto front of headline rel_rms against seconds, and against bytes.
    pub pareto_time: Vec<String>,
    pub pareto_storage: Vec<String>,
}

/// A comparison plus the files it made (`models/<name>`, text).
pub struct CompareOutcome {
    pub comparison: Comparison,
    pub files: Vec<(String, String)>,
    /// Each candidate's model as stored (parallel to `comparison.candidates`).
    pub models: Vec<Box<dyn Bsdf>>,
}

/// The measured data handed to [`compare`].
pub struct Input<'a> {
    pub sets: &'a [IncidentSet],
    pub truth: Option<(&'a dyn Bsdf, String)>,
    pub material: Option<String>,
    pub stored_blob_bytes: Option<u64>,
}

/// Bytes written, nothing kept.
struct Counter(u64);
impl Write for Counter {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0 += b.len() as u64;
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Raw and gzipped size of `text`.
pub fn sizes(text: &[u8]) -> (u64, u64) {
    let mut gz = flate2::write::GzEncoder::new(Counter(0), flate2::Compression::default());
    let _ = gz.write_all(text);
    let g = gz.finish().map(|c| c.0).unwrap_or(0);
    (text.len() as u64, g)
}
