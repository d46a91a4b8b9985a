//! The Walter et al. 2007 fit: measured samples to [`WalterParams`] per source side,
//! in seconds, reliably at the global minimum, and saying clearly when the model cannot
//! represent the material.
//!
//! # Objective
//! Ngan et al. 2005's cosine-weighted L2: `E = sqrt(Σ w [(f_meas − f_model) cos θi]² / Σ w)`,
//! with `w` each sample's solid angle (from its neighbours on the sphere,
//! [`crate::bsdf::solid_angle`]; pgII sampling is dense on peaks, so unweighted sums would fit
//! the peak patch only). It weighs squared errors by **cos² θi**; the truth metric `rel_rms`
//! ([`crate::fit::metrics`]) weighs them by cos θi. The compressed variants
//! ([`Objective::Log`], [`Objective::Cbrt`]) keep the linear weights a least-squares problem by
//! linearising the compression about the data: residuals are scaled by `g'(y)` with
//! `g = log10(y + ε)` or `(y + ε)^(1/3)`, `ε = 0.01/π`, which equals the compressed residual to
//! first order and stops the peak dominating. For raw detector exports
//! ([`FitOptions::noise`], [`weighting`]) each weight is also multiplied by 1/σ² of the
//! sample's noise (a detector floor plus a relative term, estimated from the data where no
//! figure is given), so near-horizon samples, whose floor noise is divided by |cos θout|, no
//! longer pull the fit.
//!
//! # Parameters and redundancies (REFERENCE §4)
//! Only the ratio `eta = eta_o / eta_i` matters, so the fit works with `eta_i = 1` and reports
//! `eta_o = eta · eta_i` for the `eta_i` the caller gives (default 1). `kst` and `f0t` appear
//! only as `K = kst (1 − f0t)`: `f0t` is derived from the ratio, `((eta − 1)/(eta + 1))²`, and
//! `kst = K / (1 − f0t)`. `ksr·F = a + b (1 − w)⁵` with `(a, b) = (ksr f0r, ksr (1 − f0r))`, so
//! `ksr = a + b` and `f0r = a / (a + b)`. A ratio below 1 transmits nothing in this model, so the
//! search keeps `eta > 1`.
//!
//! # Method
//! Variable projection: the linear weights `(kd, a, b)` and `K` are solved by exact
//! non-negative least squares ([`nnls`]) inside every objective evaluation, leaving a 1-D search
//! in `alpha_r` and a 2-D search in `(alpha_t, eta)` per side ([`component`]): a grid on a
//! subsample, multi-start bounded local searches, a refinement on all samples, and an honest
//! convergence test. The geometry is precomputed ([`problem`]); the objective streams it in
//! parallel. Front and back incidence get separate parameter sets. Samples found to be outliers
//! are excluded and the side refitted; the report names every problem with a fixed code.

pub mod component;
pub mod nnls;
pub mod problem;
mod report;
pub mod search;
pub mod synth;
mod warnings;
pub mod weighting;

pub use report::{FitReport, ParamsFile, PerIncident, SideDetail};
pub use warnings::{FitWarning, WarningCode};

use crate::bsdf::measured::IncidentSet;
use crate::bsdf::solid_angle::solid_angle_weights;
use crate::bsdf::walter::{WalterModel, WalterParams};
use crate::bsdf::{Dir, Side};
use crate::fit::clock::{Clock, NoClock};
use crate::fit::metrics::LOG_EPS;
use component::{fit_reflection, fit_transmission, ComponentFit, ALPHA_MAX, ALPHA_MIN, ETA_M1_MAX};
use problem::{
    refl_profile, refl_residual, trans_profile, trans_residual, ReflPoint, Threads, TransPoint,
};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;
use thiserror::Error;
pub use weighting::NoiseWeighting;

/// A per-incident relative RMS error above this is a model mismatch (3% noise gives ~0.03).
pub const MISMATCH_RMS: f64 = 0.2;

/// Which residual the fit minimises.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Objective {
    /// Ngan et al.'s cosine-weighted L2 on BSDF values.
    L2,
    /// L2 on `log10(f + ε)`, linearised about the data.
    Log,
    /// L2 on `(f + ε)^(1/3)`, linearised about the data.
    Cbrt,
}

impl Objective {
    /// The metric name written to PARAMS.json.
    pub fn metric(self) -> &'static str {
        match self {
            Objective::L2 => "ngan_l2",
            Objective::Log => "ngan_log",
            Objective::Cbrt => "ngan_cbrt",
        }
    }

    /// The per-sample factor on the squared residual for measured value `y`.
    pub fn compression_weight(self, y: f64) -> f64 {
        let t = y.max(0.0) + LOG_EPS;
        match self {
            Objective::L2 => 1.0,
            Objective::Log => 1.0 / (t * std::f64::consts::LN_10).powi(2),
            Objective::Cbrt => 1.0 / (9.0 * t.powf(4.0 / 3.0)),
        }
    }
}

impl FromStr for Objective {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "l2" => Ok(Objective::L2),
            "log" => Ok(Objective::Log),
            "cbrt" => Ok(Objective::Cbrt),
            _ => Err(format!(
                "unknown objective `{s}` (expected l2, log or cbrt)"
            )),
        }
    }
}

impl fmt::Display for Objective {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Objective::L2 => "l2",
            Objective::Log => "log",
            Objective::Cbrt => "cbrt",
        })
    }
}

/// Fit options (CLI: `--exclude-above`, `--restarts`, `--seed`, `--objective`).
#[derive(Clone, Debug, PartialEq)]
pub struct FitOptions {
    /// Samples with incident or outgoing theta (folded to 0..90) above this are unreliable and
    /// excluded, degrees.
    pub exclude_above: f64,
    /// Multi-start count per search.
    pub restarts: usize,
    /// Seed of the subsamples (results are deterministic for a given seed).
    pub seed: u64,
    pub objective: Objective,
    /// The incident-side index reported (only the ratio is identifiable).
    pub eta_i: f64,
    /// Subsample size of the global grid.
    pub grid_samples: usize,
    /// Subsample size of the multi-start local searches.
    pub refine_samples: usize,
    /// Detect outliers, exclude them and refit.
    pub reject_outliers: bool,
    /// Also weigh samples by 1/σ² of the measurement's noise (raw exports; [`weighting`]).
    pub noise: NoiseWeighting,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            exclude_above: 85.0,
            restarts: 4,
            seed: 1,
            objective: Objective::L2,
            eta_i: 1.0,
            grid_samples: 10_000,
            refine_samples: 25_000,
            reject_outliers: true,
            noise: NoiseWeighting::Off,
        }
    }
}

/// Why a fit could not run at all (problems it can report on are warnings instead).
#[derive(Debug, Error, PartialEq)]
pub enum FitError {
    #[error("set {set}: {got} weights for {expected} samples")]
    WeightCount {
        set: usize,
        expected: usize,
        got: usize,
    },
    #[error("set {set} ({incident}): solid-angle weights: {message}")]
    Weights {
        set: usize,
        incident: String,
        message: String,
    },
    #[error("no usable samples: {0}")]
    NoSamples(String),
    #[error("option {name}: {message}")]
    BadOption { name: &'static str, message: String },
}

/// A fit: the model, the report, and the details.
#[derive(Clone, Debug, PartialEq)]
pub struct WalterFit {
    pub front: Option<WalterParams>,
    pub back: Option<WalterParams>,
    pub fit: FitReport,
    pub details: Vec<SideDetail>,
    /// Whether the fit weighed samples by the noise model too ([`FitOptions::noise`]; a set
    /// whose noise cannot be estimated keeps its solid-angle weights).
    pub noise_weighted: bool,
}

impl WalterFit {
    pub fn model(&self) -> WalterModel {
        WalterModel {
            front: self.front,
            back: self.back,
        }
    }
    pub fn params_file(&self) -> ParamsFile {
        ParamsFile {
            model: "walter".into(),
            front: self.front,
            back: self.back,
            fit: self.fit.clone(),
            units: None,
            noise_weighted: self.noise_weighted.then_some(true),
        }
    }
    pub fn has_warning(&self, code: WarningCode) -> bool {
        self.fit.warnings.iter().any(|w| w.code == code)
    }
    pub fn warning(&self, code: WarningCode) -> Option<&FitWarning> {
        self.fit.warnings.iter().find(|w| w.code == code)
    }
}

/// One incident direction (all sets sharing it).
#[derive(Clone, Copy, Debug)]
struct Group {
    incident: Dir,
}

/// The prepared samples of one source side.
#[derive(Clone, Debug, Default)]
struct SideData {
    refl: Vec<ReflPoint>,
    trans: Vec<TransPoint>,
    /// `(group, start, end)` ranges into `refl` and `trans`.
    refl_ranges: Vec<(usize, usize, usize)>,
    trans_ranges: Vec<(usize, usize, usize)>,
    wsum: f64,
}

impl SideData {
    fn len(&self) -> usize {
        self.refl.len() + self.trans.len()
    }
}

/// Samples prepared for fitting: geometry precomputed once, reusable for many evaluations.
#[derive(Clone, Debug)]
pub struct Prepared {
    sides: [SideData; 2],
    groups: Vec<Group>,
    opts: FitOptions,
    nonfinite: usize,
}

fn side_index(s: Side) -> usize {
    match s {
        Side::Front => 0,
        Side::Back => 1,
    }
}

/// Fits `sets`, computing each set's solid-angle weights from its samples' neighbours.
/// Untimed ([`fit_timed`] measures `fit.seconds`).
pub fn fit(sets: &[IncidentSet], opts: &FitOptions) -> Result<WalterFit, FitError> {
    fit_timed(sets, opts, &NoClock)
}

/// [`fit`], with the fit's seconds (weights excluded) measured by `clock`.
pub fn fit_timed(
    sets: &[IncidentSet],
    opts: &FitOptions,
    clock: &dyn Clock,
) -> Result<WalterFit, FitError> {
    let weights = weights_for(sets)?;
    fit_weighted_timed(sets, &weights, opts, clock)
}

/// Solid-angle weights of each set's outgoing directions, the sets in parallel. Each set's
/// weights depend on that set alone, so the result does not depend on the thread count; on
/// failure the error is the first failing set's.
pub fn weights_for(sets: &[IncidentSet]) -> Result<Vec<Vec<f64>>, FitError> {
    let each: Vec<Result<Vec<f64>, FitError>> = sets
        .par_iter()
        .enumerate()
        .map(|(k, s)| {
            if s.samples.is_empty() {
                return Ok(Vec::new());
            }
            let dirs: Vec<Dir> = s.samples.iter().map(|x| x.outgoing).collect();
            solid_angle_weights(&dirs).map_err(|e| FitError::Weights {
                set: k,
                incident: s.incident.angles().to_string(),
                message: e.to_string(),
            })
        })
        .collect();
    each.into_iter().collect()
}

/// Fits `sets` with explicit per-sample solid-angle weights (`weights[k][j]` for sample `j` of
/// set `k`). Untimed: `fit.seconds` is 0 ([`fit_weighted_timed`] times it).
pub fn fit_weighted(
    sets: &[IncidentSet],
    weights: &[Vec<f64>],
    opts: &FitOptions,
) -> Result<WalterFit, FitError> {
    fit_weighted_timed(sets, weights, opts, &NoClock)
}

/// [`fit_weighted`], with `fit.seconds` measured by `clock`.
pub fn fit_weighted_timed(
    sets: &[IncidentSet],
    weights: &[Vec<f64>],
    opts: &FitOptions,
    clock: &dyn Clock,
) -> Result<WalterFit, FitError> {
    let start = clock.seconds();
    let mut prep = Prepared::new(sets, weights, opts)?;
    let mut fit = prep.fit();
    fit.fit.seconds = clock.seconds() - start;
    Ok(fit)
}

fn fold_cos(z: f64) -> f64 {
    z.abs()
}

/// The options and weights a fit can use: `exclude_above` in (0, 90], a positive `eta_i`,
/// one weight per sample of every set.
fn check_inputs(
    sets: &[IncidentSet],
    weights: &[Vec<f64>],
    opts: &FitOptions,
) -> Result<(), FitError> {
    if !(opts.exclude_above > 0.0 && opts.exclude_above <= 90.0) {
        return Err(FitError::BadOption {
            name: "exclude-above",
            message: format!("must be in (0, 90] degrees, got {}", opts.exclude_above),
        });
    }
    if !(opts.eta_i.is_finite() && opts.eta_i > 0.0) {
        return Err(FitError::BadOption {
            name: "eta-i",
            message: format!("must be a positive number, got {}", opts.eta_i),
        });
    }
    if weights.len() != sets.len() {
        return Err(FitError::WeightCount {
            set: weights.len().min(sets.len()),
            expected: sets.len(),
            got: weights.len(),
        });
    }
    for (k, (set, w)) in sets.iter().zip(weights).enumerate() {
        if w.len() != set.samples.len() {
            return Err(FitError::WeightCount {
                set: k,
                expected: set.samples.len(),
                got: w.len(),
            });
        }
    }
    Ok(())
}

/// Which samples of one set the fit uses, and their fit weights: the cheap per-set pass
/// (sets in parallel). The points themselves are built afterwards straight into the side's
/// arrays ([`SideData::build`]).
#[derive(Default)]
struct SetChoice {
    /// Usable samples in sample order: index, fit weight, whether it is a reflection.
    picked: Vec<(u32, f64, bool)>,
    nonfinite: usize,
}

impl SetChoice {
    /// The usable samples of `set` (weights `w`) with their fit weights, and how many were
    /// skipped as non-finite.
    fn of(set: &IncidentSet, w: &[f64], opts: &FitOptions, min_cos: f64) -> SetChoice {
        let i = set.incident.vec();
        let cos2 = i.z * i.z;
        let noise = opts.noise.factors(set, w, min_cos);
        let mut out = SetChoice {
            picked: Vec::with_capacity(set.samples.len()),
            nonfinite: 0,
        };
        for (j, (s, &wsa)) in set.samples.iter().zip(w).enumerate() {
            let o = s.outgoing.vec();
            if !(s.value.is_finite() && wsa.is_finite() && wsa >= 0.0 && o.is_finite()) {
                out.nonfinite += 1;
                continue;
            }
            if fold_cos(o.z) < min_cos {
                continue;
            }
            let q = noise.as_ref().map_or(1.0, |q| q[j]);
            let wt = wsa * cos2 * opts.objective.compression_weight(s.value) * q;
            out.picked.push((j as u32, wt, i.z * o.z > 0.0));
        }
        out
    }
}

/// One set on its way into a side: its group, the set, its solid-angle weights, its choice.
type Member<'a> = (usize, &'a IncidentSet, &'a [f64], &'a SetChoice);

/// A side's sample weights `(w, wsa)` and `wsum`, to undo outlier masking.
struct SavedWeights {
    refl: Vec<(f64, f64)>,
    trans: Vec<(f64, f64)>,
    wsum: f64,
}

impl SideData {
    fn weights(&self) -> SavedWeights {
        SavedWeights {
            refl: self.refl.iter().map(|q| (q.w, q.wsa)).collect(),
            trans: self.trans.iter().map(|q| (q.w, q.wsa)).collect(),
            wsum: self.wsum,
        }
    }

    fn restore(&mut self, saved: SavedWeights) {
        for (q, (w, wsa)) in self.refl.iter_mut().zip(saved.refl) {
            (q.w, q.wsa) = (w, wsa);
        }
        for (q, (w, wsa)) in self.trans.iter_mut().zip(saved.trans) {
            (q.w, q.wsa) = (w, wsa);
        }
        self.wsum = saved.wsum;
    }

    /// The side's points from the chosen samples of its sets (`(group, set, choice)` in set
    /// order): the order-dependent parts (ranges, `wsum` in sample order) in one pass, the
    /// points by an indexed parallel collect that writes each straight into its place.
    fn build(members: &[Member]) -> SideData {
        let mut sd = SideData::default();
        let (mut refl_at, mut trans_at) = (Vec::new(), Vec::new());
        for (m, &(g, _, w, choice)) in members.iter().enumerate() {
            let (r0, t0) = (refl_at.len(), trans_at.len());
            for &(j, wt, is_refl) in &choice.picked {
                sd.wsum += w[j as usize];
                if is_refl {
                    refl_at.push((m as u32, j, wt));
                } else {
                    trans_at.push((m as u32, j, wt));
                }
            }
            if refl_at.len() > r0 {
                sd.refl_ranges.push((g, r0, refl_at.len()));
            }
            if trans_at.len() > t0 {
                sd.trans_ranges.push((g, t0, trans_at.len()));
            }
        }
        let sample = |&(m, j, wt): &(u32, u32, f64)| {
            let (_, set, w, _) = members[m as usize];
            let s = &set.samples[j as usize];
            (
                set.incident.vec(),
                s.outgoing.vec(),
                s.value,
                wt,
                w[j as usize],
            )
        };
        sd.refl = refl_at
            .par_iter()
            .map(|x| {
                let (i, o, y, wt, wsa) = sample(x);
                ReflPoint::new(i, o, y, wt, wsa)
            })
            .collect();
        sd.trans = trans_at
            .par_iter()
            .map(|x| {
                let (i, o, y, wt, wsa) = sample(x);
                TransPoint::new(i, o, y, wt, wsa)
            })
            .collect();
        sd
    }
}

impl Prepared {
    /// Precomputes the geometry and weights; applies `exclude_above`.
    pub fn new(
        sets: &[IncidentSet],
        weights: &[Vec<f64>],
        opts: &FitOptions,
    ) -> Result<Prepared, FitError> {
        check_inputs(sets, weights, opts)?;
        let min_cos = opts.exclude_above.to_radians().cos().max(1e-6);
        let usable = |set: &IncidentSet| {
            let i = set.incident.vec();
            fold_cos(i.z) >= min_cos && i.is_finite()
        };
        // Which samples each set contributes, sets in parallel; groups, ranges and sums
        // below in set order.
        let chosen: Vec<Option<SetChoice>> = sets
            .par_iter()
            .zip(weights)
            .map(|(set, w)| usable(set).then(|| SetChoice::of(set, w, opts, min_cos)))
            .collect();
        let mut groups: Vec<Group> = Vec::new();
        let mut nonfinite = 0;
        let mut members: [Vec<Member>; 2] = Default::default();
        for ((set, w), choice) in sets.iter().zip(weights).zip(&chosen) {
            let Some(choice) = choice else { continue };
            let g = match groups
                .iter()
                .position(|g| g.incident.angle_to(set.incident) < 1e-9)
            {
                Some(g) => g,
                None => {
                    groups.push(Group {
                        incident: set.incident,
                    });
                    groups.len() - 1
                }
            };
            nonfinite += choice.nonfinite;
            members[side_index(set.incident.side())].push((g, set, w, choice));
        }
        let sides = [SideData::build(&members[0]), SideData::build(&members[1])];
        let total: usize = sides.iter().map(|s| s.len()).sum();
        if total == 0 {
            return Err(FitError::NoSamples(format!(
                "{} sets, {} samples, none left after excluding theta above {} degrees{}",
                sets.len(),
                sets.iter().map(|s| s.samples.len()).sum::<usize>(),
                opts.exclude_above,
                if nonfinite > 0 {
                    format!(" and {nonfinite} non-finite values")
                } else {
                    String::new()
                }
            )));
        }
        Ok(Prepared {
            sides,
            groups,
            opts: opts.clone(),
            nonfinite,
        })
    }

    /// Samples used.
    pub fn samples(&self) -> usize {
        self.sides.iter().map(|s| s.len()).sum()
    }

    /// Whether a side has any samples.
    pub fn has_side(&self, side: Side) -> bool {
        self.sides[side_index(side)].len() > 0
    }

    fn total_wsum(&self) -> f64 {
        self.sides.iter().map(|s| s.wsum).sum()
    }

    /// The objective `E` of an explicit model (direct residuals, no re-solve of the linear
    /// weights). A side without parameters counts as the zero model.
    pub fn objective(&self, model: &WalterModel) -> f64 {
        let mut sum = 0.0;
        for (sd, p) in self.sides.iter().zip([model.front, model.back]) {
            match p {
                Some(p) => {
                    let c = [p.kd, p.ksr * p.f0r, p.ksr * (1.0 - p.f0r)];
                    sum += refl_residual(&sd.refl, p.alpha_r, c);
                    let k = p.kst * (1.0 - p.f0t);
                    sum += trans_residual(&sd.trans, p.alpha_t, p.eta_o / p.eta_i, k);
                }
                None => {
                    sum += sd.refl.iter().map(|q| q.w * q.y * q.y).sum::<f64>();
                    sum += sd.trans.iter().map(|q| q.w * q.y * q.y).sum::<f64>();
                }
            }
        }
        (sum / self.total_wsum().max(f64::MIN_POSITIVE)).sqrt()
    }

    /// The profile (variable-projection) objective `E` of one side at fixed nonlinear
    /// parameters, with the linear weights solved by NNLS; also the resulting parameters.
    pub fn profile(&self, side: Side, alpha_r: f64, alpha_t: f64, eta: f64) -> (f64, WalterParams) {
        let sd = &self.sides[side_index(side)];
        let (rr, c) = refl_profile(&sd.refl, alpha_r, Threads::Many);
        let (rt, k) = trans_profile(&sd.trans, alpha_t, eta, Threads::Many);
        let p = self.params(c, alpha_r, k, alpha_t, eta);
        (((rr + rt) / sd.wsum.max(f64::MIN_POSITIVE)).sqrt(), p)
    }

    fn params(&self, c: [f64; 3], alpha_r: f64, k: f64, alpha_t: f64, eta: f64) -> WalterParams {
        let ksr = c[1] + c[2];
        let f0t = ((eta - 1.0) / (eta + 1.0)).powi(2);
        WalterParams {
            kd: c[0],
            ksr,
            f0r: if ksr > 0.0 { c[1] / ksr } else { 0.0 },
            alpha_r,
            kst: k / (1.0 - f0t),
            eta_i: self.opts.eta_i,
            eta_o: eta * self.opts.eta_i,
            f0t,
            alpha_t,
        }
    }

    fn fit_side(&self, s: usize) -> (ComponentFit, ComponentFit) {
        let sd = &self.sides[s];
        // Independent problems (no shared parameter): side by side.
        rayon::join(
            || fit_reflection(&sd.refl, &self.opts),
            || fit_transmission(&sd.trans, &self.opts),
        )
    }

    fn side_params(&self, r: &ComponentFit, t: &ComponentFit) -> WalterParams {
        let c = [r.linear[0], r.linear[1], r.linear[2]];
        self.params(
            c,
            r.nonlinear[0],
            t.linear[0],
            t.nonlinear[0],
            t.nonlinear[1],
        )
    }

    /// Runs the fit (outlier rejection masks samples in place, hence `&mut`).
    pub fn fit(&mut self) -> WalterFit {
        let mut details = Vec::new();
        let mut params: [Option<WalterParams>; 2] = [None, None];
        for s in 0..2 {
            if self.sides[s].len() == 0 {
                continue;
            }
            let side = if s == 0 { Side::Front } else { Side::Back };
            let (mut r, mut t) = self.fit_side(s);
            let mut outliers = 0;
            if self.opts.reject_outliers {
                // Each pass flags against a robust noise scale and a falling floor (200%, 100%,
                // 25%): a fit still biased by the outliers flags only the gross ones, and each
                // cleaner refit the rest.
                // The weights as they were, taken when the first sample is masked.
                let mut saved: Option<SavedWeights> = None;
                for floor in [2.0, 1.0, 0.25] {
                    let p = self.side_params(&r, &t);
                    let n = self.mask_outliers(s, &p, floor, &mut saved);
                    if n == 0 {
                        break;
                    }
                    outliers += n;
                    (r, t) = self.fit_side(s);
                }
                // Rejection is only trusted when the model then represents what is left; if
                // not, this is a model mismatch, not outliers: restore everything.
                if outliers > 0 {
                    let p = self.side_params(&r, &t);
                    let model = if s == 0 {
                        WalterModel {
                            front: Some(p),
                            back: None,
                        }
                    } else {
                        WalterModel {
                            front: None,
                            back: Some(p),
                        }
                    };
                    let too_many = outliers as f64 > 0.15 * self.sides[s].len() as f64;
                    if too_many
                        || self
                            .per_incident(&model)
                            .iter()
                            .any(|x| x.rel_rms > MISMATCH_RMS)
                    {
                        if let Some(w) = saved.take() {
                            self.sides[s].restore(w);
                        }
                        outliers = 0;
                        (r, t) = self.fit_side(s);
                    }
                }
            }
            params[s] = Some(self.side_params(&r, &t));
            details.push(SideDetail {
                side,
                reflection: r,
                transmission: t,
                outliers,
            });
        }
        let model = WalterModel {
            front: params[0],
            back: params[1],
        };
        let per_incident = self.per_incident(&model);
        let converged = details
            .iter()
            .all(|d| d.reflection.converged() && d.transmission.converged());
        let warnings = self.warnings(&details, &params, &per_incident);
        WalterFit {
            noise_weighted: !matches!(self.opts.noise, NoiseWeighting::Off),
            front: params[0],
            back: params[1],
            fit: FitReport {
                samples: self.samples(),
                restarts: self.opts.restarts,
                seconds: 0.0,
                objective: self.objective(&model),
                metric: self.opts.objective.metric().into(),
                converged,
                warnings,
                per_incident,
            },
            details,
        }
    }

    /// Flags samples far from the fit. The relative residual `r = (y − m)/(|m| + floor)`
    /// (floor: 1% of the component's RMS value) is compared with its median over the side; the
    /// robust noise scale is 1.4826 × the median absolute deviation. A sample is flagged when it
    /// deviates by more than max(6 σ, `floor`) (σ from samples where the model is above the floor). Flagged samples get weight 0 and the count is
    /// returned, unless more than 25% are flagged: that is not a few outliers but a model that
    /// does not fit, and nothing is masked. Before the first sample is masked the weights are
    /// saved into `saved` (if empty), so a rejected rejection can be undone. Kept whole: the
    /// side's reflection and transmission residuals are pooled into one median and one noise
    /// scale, and the flags index both.
    fn mask_outliers(
        &mut self,
        s: usize,
        p: &WalterParams,
        floor: f64,
        saved: &mut Option<SavedWeights>,
    ) -> usize {
        let sd = &self.sides[s];
        let rms = |ys: &mut dyn Iterator<Item = (f64, f64)>| {
            let (mut a, mut b) = (0.0, 0.0);
            for (y, w) in ys {
                a += w * y * y;
                b += w;
            }
            if b > 0.0 {
                (a / b).sqrt()
            } else {
                0.0
            }
        };
        let fr = 0.01 * rms(&mut sd.refl.iter().map(|q| (q.y, q.wsa)));
        let ft = 0.01 * rms(&mut sd.trans.iter().map(|q| (q.y, q.wsa)));
        let a2r = p.alpha_r * p.alpha_r;
        let a2t = p.alpha_t * p.alpha_t;
        let eta = p.eta_o / p.eta_i;
        let c = [p.kd, p.ksr * p.f0r, p.ksr * (1.0 - p.f0r)];
        let k = p.kst * (1.0 - p.f0t);
        // Relative residuals (NaN marks samples already excluded), and whether the model is
        // above the floor there: the noise scale comes from samples where the model is not
        // negligible (where both the model and the data are ~0 the residual is exactly 0 and
        // would make the MAD vanish).
        let rel_of = |y: f64, m: f64, wsa: f64, floor: f64| {
            let r = if wsa > 0.0 {
                (y - m) / (m.abs() + floor)
            } else {
                f64::NAN
            };
            (r, m > floor)
        };
        let mut scored: Vec<(f64, bool)> = sd
            .refl
            .par_iter()
            .map(|q| {
                let x = q.row(a2r);
                rel_of(q.y, c[0] * x[0] + c[1] * x[1] + c[2] * x[2], q.wsa, fr)
            })
            .collect();
        scored.par_extend(
            sd.trans
                .par_iter()
                .map(|q| rel_of(q.y, k * q.lobe(a2t, eta), q.wsa, ft)),
        );
        let rel: Vec<f64> = scored.par_iter().map(|x| x.0).collect();
        let mut live: Vec<f64> = scored
            .iter()
            .filter(|(v, big)| *big && v.is_finite())
            .map(|x| x.0)
            .collect();
        drop(scored);
        let live_count = rel.iter().filter(|v| v.is_finite()).count();
        if live.len() < 20 {
            return 0;
        }
        let mid = live.len() / 2;
        let med = *live.select_nth_unstable_by(mid, f64::total_cmp).1;
        for v in live.iter_mut() {
            *v = (*v - med).abs();
        }
        let mad = *live.select_nth_unstable_by(mid, f64::total_cmp).1;
        let limit = (6.0 * 1.4826 * mad).max(floor);
        let flags: Vec<bool> = rel
            .par_iter()
            .map(|v| v.is_finite() && (v - med).abs() > limit)
            .collect();
        let n = flags.iter().filter(|&&b| b).count();
        // A handful among many is not worth a refit; more than a quarter is a mismatch.
        if (n as f64) < 1e-4 * live_count as f64 || n as f64 > 0.25 * live_count as f64 {
            return 0;
        }
        let sd = &mut self.sides[s];
        if saved.is_none() {
            *saved = Some(sd.weights());
        }
        let nr = sd.refl.len();
        for (q, &f) in sd.refl.iter_mut().zip(&flags[..nr]) {
            if f {
                sd.wsum -= q.wsa;
                q.w = 0.0;
                q.wsa = 0.0;
            }
        }
        for (q, &f) in sd.trans.iter_mut().zip(&flags[nr..]) {
            if f {
                sd.wsum -= q.wsa;
                q.w = 0.0;
                q.wsa = 0.0;
            }
        }
        n
    }
}
