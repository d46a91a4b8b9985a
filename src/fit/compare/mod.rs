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
pub struct Outcome {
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

struct Fits {
    walter: Option<WalterFit>,
    ward: Option<WardModel>,
    notes: Vec<String>,
}

fn fit_routes(
    sets: &[IncidentSet],
    weights: Option<&[Vec<f64>]>,
    opts: &CompareOptions,
    need: (bool, bool),
) -> Fits {
    let mut notes = Vec::new();
    let walter = if need.0 {
        let r = match weights {
            Some(w) => walter::fit_weighted(sets, w, &opts.walter),
            None => walter::fit(sets, &opts.walter),
        };
        r.map_err(|e| notes.push(format!("Walter fit: {e}"))).ok()
    } else {
        None
    };
    let ward = if need.1 {
        ward::fit(&within_limit(sets, opts.max_theta_out), &opts.ward)
            .map(|(m, _)| m)
            .map_err(|e| notes.push(format!("Ward route: {e}")))
            .ok()
    } else {
        None
    };
    Fits {
        walter,
        ward,
        notes,
    }
}

/// The sets without their samples beyond `max_theta_out` (what the Ward route is fitted to).
/// The route is data-driven: it reproduces what it is given, and beyond the limit raw detector
/// noise divided by |cos θout| exceeds the real signal many times over. The held-out figures
/// leave those samples out as well, and the Walter fit has its own limit (`exclude_above`).
fn within_limit(sets: &[IncidentSet], max_theta_out: f64) -> Vec<IncidentSet> {
    let c = heldout::min_cos(max_theta_out);
    sets.iter()
        .map(|s| IncidentSet {
            samples: s
                .samples
                .iter()
                .filter(|x| x.outgoing.z().abs() >= c)
                .copied()
                .collect(),
            ..s.clone()
        })
        .collect()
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

fn measured_size(sets: &[IncidentSet], stored: Option<u64>) -> MeasuredSize {
    use crate::formats::pabopto::{write, WriteHeader};
    let mut raw = Counter(0);
    let mut gz = flate2::write::GzEncoder::new(Counter(0), flate2::Compression::fast());
    for s in sets {
        let mut buf: Vec<u8> = Vec::new();
        if write(s, &WriteHeader::default(), &mut buf).is_ok() {
            let _ = raw.write_all(&buf);
            let _ = gz.write_all(&buf);
        }
    }
    let gzb = gz.finish().map(|c| c.0).unwrap_or(0);
    let mut comps: Vec<Component> = sets.iter().map(|s| s.component).collect();
    comps.sort();
    comps.dedup();
    MeasuredSize {
        sets: sets.len(),
        samples: sets.iter().map(|s| s.samples.len()).sum(),
        incident: heldout::distinct_directions(sets)
            .iter()
            .map(|d| d.angles())
            .collect(),
        components: comps.iter().map(|c| c.name()).collect(),
        pabopto_bytes: raw.0,
        pabopto_gzip_bytes: gzb,
        stored_blob_bytes: stored,
    }
}

/// Runs the comparison; `meter` measures each fit's and build's peak memory, `clock` its
/// seconds. `progress` receives a fraction in 0..1 and a stage name.
pub fn compare(
    input: &Input<'_>,
    opts: &CompareOptions,
    meter: &dyn Meter,
    clock: &dyn Clock,
    progress: &dyn Fn(f64, &str),
) -> Result<Outcome, CompareError> {
    let sets = input.sets;
    if sets.iter().all(|s| s.samples.is_empty()) {
        return Err(CompareError::NoData);
    }
    if opts.candidates.is_empty() {
        return Err(CompareError::BadOption {
            name: "candidates",
            message: "no candidate named".into(),
        });
    }
    if !(opts.sample_fraction > 0.0 && opts.sample_fraction < 0.5) {
        return Err(CompareError::BadOption {
            name: "sample-fraction",
            message: format!("must be in (0, 0.5), got {}", opts.sample_fraction),
        });
    }
    if !(opts.max_theta_out > 0.0 && opts.max_theta_out <= 90.0) {
        return Err(CompareError::BadOption {
            name: "max-theta-out",
            message: format!("must be in (0, 90] degrees, got {}", opts.max_theta_out),
        });
    }
    let need = (
        opts.candidates.iter().any(|c| c.method() == Method::Walter),
        opts.candidates.iter().any(|c| c.method() == Method::Ward),
    );
    progress(0.0, "solid-angle weights");
    let weights = walter::weights_for(sets).map_err(|e| CompareError::Weights(e.to_string()))?;

    // The fits on all data, each timed and metered on its own.
    progress(0.05, "Walter fit");
    let mut walter_fit = None;
    let t = clock.seconds();
    let walter_peak = if need.0 {
        meter.measure(&mut || walter_fit = Some(walter::fit_weighted(sets, &weights, &opts.walter)))
    } else {
        None
    };
    let walter_s = clock.seconds() - t;
    let mut failed: Vec<(String, String)> = Vec::new();
    let walter_fit = match walter_fit {
        Some(Ok(f)) => Some(f),
        Some(Err(e)) => {
            failed.push(("walter".into(), e.to_string()));
            None
        }
        None => None,
    };
    progress(0.15, "Ward route");
    let mut ward_fit = None;
    let t = clock.seconds();
    let ward_peak = if need.1 {
        let within = within_limit(sets, opts.max_theta_out);
        meter.measure(&mut || ward_fit = Some(ward::fit(&within, &opts.ward)))
    } else {
        None
    };
    let ward_s = clock.seconds() - t;
    let ward_model = match ward_fit {
        Some(Ok((m, _))) => Some(m),
        Some(Err(e)) => {
            failed.push(("ward".into(), e.to_string()));
            None
        }
        None => None,
    };

    let meta = Metadata {
        name: opts.name.clone(),
        manufacturer: "goniod".into(),
        comment: Some(format!("goniod {} comparison candidate", crate::VERSION)),
        ..Metadata::default()
    }
    .with_units(&opts.units);
    let measured_dirs = heldout::distinct_directions(sets);
    let mut comps: Vec<Component> = sets.iter().map(|s| s.component).collect();
    comps.sort();
    comps.dedup();

    // Build every candidate, one after another (each build is parallel inside).
    let mut rows: Vec<Candidate> = Vec::new();
    let mut files = Vec::new();
    let mut models: Vec<Box<dyn Bsdf>> = Vec::new();
    let n = opts.candidates.len() as f64;
    for (k, &spec) in opts.candidates.iter().enumerate() {
        progress(0.2 + 0.4 * k as f64 / n, &format!("building {spec}"));
        let mut built = None;
        let t = clock.seconds();
        let peak = meter.measure(&mut || {
            built = Some(candidates::build(
                spec,
                walter_fit.as_ref(),
                ward_model.as_ref(),
                &meta,
                &opts.units,
                opts.klems_strata,
            ))
        });
        let out_s = clock.seconds() - t;
        let built = match built {
            Some(Ok(b)) => b,
            Some(Err(e)) => {
                failed.push((spec.to_string(), e));
                continue;
            }
            None => continue,
        };
        let (fit_s, fit_peak) = match spec.method() {
            Method::Walter => (walter_s, walter_peak),
            Method::Ward => (ward_s, ward_peak),
        };
        let (bytes, gzip_bytes) = sizes(built.text.as_bytes());
        let mut per_incident = Vec::new();
        let truth_error = input.truth.as_ref().map(|(truth, _)| {
            let e = error::truth_errors(
                *truth,
                built.bsdf.as_ref(),
                &measured_dirs,
                &comps,
                opts.grid,
            );
            let s = error::summarise(&e);
            per_incident.extend(e);
            s
        });
        let file = format!("models/{}", spec.file_name());
        rows.push(Candidate {
            label: spec.to_string(),
            method: spec.method(),
            format: spec.format().into(),
            resolution: spec.resolution(),
            file: file.clone(),
            fit_seconds: fit_s,
            output_seconds: out_s,
            seconds: fit_s + out_s,
            peak_bytes: match (fit_peak, peak) {
                (Some(a), Some(b)) => Some(a.max(b)),
                (a, b) => a.or(b),
            },
            bytes,
            gzip_bytes,
            error: truth_error.unwrap_or_default(),
            error_source: if truth_error.is_some() {
                "truth"
            } else {
                "heldout"
            }
            .into(),
            truth_error,
            heldout_error: None,
            heldout_samples_error: None,
            heldout_directions_error: None,
            per_incident,
        });
        files.push((file, built.text));
        models.push(built.bsdf);
    }
    if rows.is_empty() {
        return Err(CompareError::AllFailed(
            failed
                .iter()
                .map(|(a, b)| format!("{a}: {b}"))
                .collect::<Vec<_>>()
                .join("; "),
        ));
    }

    // Held-out errors: the routes refitted without a random share of samples, and without
    // each left-out direction; every candidate's cells applied to those fits.
    let min_cos = heldout::min_cos(opts.max_theta_out);
    let noise_models: Vec<Option<noise::NoiseModel>> =
        sets.iter().map(noise::NoiseModel::estimate).collect();
    let mut info = HeldoutInfo {
        sample_fraction: opts.sample_fraction,
        seed: opts.seed,
        max_theta_out: opts.max_theta_out,
        beyond_limit: heldout::beyond_limit(sets, opts.max_theta_out),
        ..HeldoutInfo::default()
    };
    let specs: Vec<CandidateSpec> = rows.iter().filter_map(|r| r.label.parse().ok()).collect();
    let mut held: Vec<Vec<IncidentError>> = vec![Vec::new(); rows.len()];
    progress(0.6, "held-out samples");
    let (train, idx) = heldout::split_samples(sets, opts.seed, opts.sample_fraction);
    let f = fit_routes(&train, None, opts, need);
    info.notes
        .extend(f.notes.iter().map(|n| format!("samples held out: {n}")));
    let heldout_at = HeldoutAt {
        sets,
        weights: &weights,
        min_cos,
    };
    score_heldout(&f, &specs, &heldout_at, Some(&idx), None, &mut held);
    let mut noise_entries: Vec<IncidentError> = Vec::new();
    for (j, s) in sets.iter().enumerate() {
        if let Some(m) = &noise_models[j] {
            let sums = noise::sums(m, s, &weights[j], Some(&idx[j]), min_cos);
            if sums.weight > 0.0 {
                noise_entries.push(IncidentError::from_sums(
                    s.incident,
                    s.component,
                    ErrorKind::Samples,
                    sums,
                ));
            }
        }
    }
    let left = heldout::left_out_directions(sets, opts.left_out.min(heldout::MAX_LEFT_OUT));
    for (k, &d) in left.iter().enumerate() {
        progress(
            0.7 + 0.28 * k as f64 / left.len() as f64,
            &format!("leaving out {}", d.angles()),
        );
        let reduced = heldout::without_direction(sets, d);
        let f = fit_routes(&reduced, None, opts, need);
        info.notes.extend(
            f.notes
                .iter()
                .map(|n| format!("without {}: {n}", d.angles())),
        );
        score_heldout(&f, &specs, &heldout_at, None, Some(d), &mut held);
        for (j, s) in sets.iter().enumerate() {
            if s.incident.angle_to(d) >= 1e-6 {
                continue;
            }
            if let Some(m) = &noise_models[j] {
                let sums = noise::sums(m, s, &weights[j], None, min_cos);
                if sums.weight > 0.0 {
                    noise_entries.push(IncidentError::from_sums(
                        s.incident,
                        s.component,
                        ErrorKind::Direction,
                        sums,
                    ));
                }
            }
        }
    }
    if !noise_entries.is_empty() {
        let of = |k: ErrorKind| {
            noise_entries
                .iter()
                .any(|e| e.kind == k)
                .then(|| error::summarise(noise_entries.iter().filter(|e| e.kind == k)))
        };
        info.noise = Some(error::summarise(&noise_entries));
        info.noise_samples = of(ErrorKind::Samples);
        info.noise_directions = of(ErrorKind::Direction);
    }
    info.noise_models = noise_models;
    info.left_out = left.iter().map(|d| d.angles()).collect();
    for (row, h) in rows.iter_mut().zip(held) {
        if h.is_empty() {
            continue;
        }
        let all = error::summarise(&h);
        let samples = h.iter().filter(|e| e.kind == ErrorKind::Samples);
        let dirs = h.iter().filter(|e| e.kind == ErrorKind::Direction);
        row.heldout_samples_error = Some(error::summarise(samples));
        row.heldout_directions_error = h
            .iter()
            .any(|e| e.kind == ErrorKind::Direction)
            .then(|| error::summarise(dirs));
        row.heldout_error = Some(all);
        if row.truth_error.is_none() {
            row.error = all;
        }
        row.per_incident.extend(h);
    }

    let err: Vec<f64> = rows.iter().map(|r| r.error.rel_rms).collect();
    let pt: Vec<(f64, f64)> = rows
        .iter()
        .zip(&err)
        .map(|(r, &e)| (r.seconds, e))
        .collect();
    let ps: Vec<(f64, f64)> = rows
        .iter()
        .zip(&err)
        .map(|(r, &e)| (r.bytes as f64, e))
        .collect();
    let label = |i: usize| rows[i].label.clone();
    let pareto_time = pareto::front(&pt).into_iter().map(label).collect();
    let pareto_storage = pareto::front(&ps).into_iter().map(label).collect();
    progress(1.0, "done");
    Ok(Outcome {
        comparison: Comparison {
            version: 1,
            material: input.material.clone(),
            truth: input.truth.as_ref().map(|t| t.1.clone()),
            error_source: if input.truth.is_some() {
                "truth"
            } else {
                "heldout"
            }
            .into(),
            measured: measured_size(sets, input.stored_blob_bytes),
            units: opts.units.clone(),
            heldout: info,
            candidates: rows,
            failed,
            pareto_time,
            pareto_storage,
        },
        files,
        models,
    })
}

/// The measured data the held-out figures are taken at.
struct HeldoutAt<'a> {
    sets: &'a [IncidentSet],
    weights: &'a [Vec<f64>],
    /// Samples with a smaller `|cos θout|` are left out.
    min_cos: f64,
}

/// Held-out entries of every candidate for one reduced fit: at the held-out samples `idx`
/// of every set, or at every sample of the sets at direction `left`.
fn score_heldout(
    f: &Fits,
    specs: &[CandidateSpec],
    at: &HeldoutAt<'_>,
    idx: Option<&[Vec<usize>]>,
    left: Option<Dir>,
    out: &mut [Vec<IncidentError>],
) {
    let walter_model = f.walter.as_ref().map(|w| w.model());
    for (k, spec) in specs.iter().enumerate() {
        let model: &dyn Bsdf = match (spec.method(), &walter_model, &f.ward) {
            (Method::Walter, Some(w), _) => w,
            (Method::Ward, _, Some(m)) => m,
            _ => continue,
        };
        let q = Quantized {
            model,
            cells: spec.cells(),
        };
        use rayon::prelude::*;
        let (weights, c) = (at.weights, at.min_cos);
        let entries: Vec<IncidentError> = at
            .sets
            .par_iter()
            .enumerate()
            .filter_map(|(j, s)| match (idx, left) {
                (Some(idx), _) => {
                    heldout::sample_error(&q, s, &weights[j], Some(&idx[j]), ErrorKind::Samples, c)
                }
                (None, Some(d)) if s.incident.angle_to(d) < 1e-6 => {
                    heldout::sample_error(&q, s, &weights[j], None, ErrorKind::Direction, c)
                }
                _ => None,
            })
            .collect();
        out[k].extend(entries);
    }
}
