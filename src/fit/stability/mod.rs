//! The stability study: where does a fitting method's output stop being trustworthy? (core
//! layer, pure: no I/O.)
//!
//! A study repeats each method's fit on one base scan under controlled perturbations
//! ([`perturb`]: noise, fewer incident directions, fewer samples per path, outliers, a blind
//! zone), several seeds per level, and summarises each level by the median and IQR over seeds
//! ([`summary`]) of the errors against a reference and of the method's own outputs:
//!
//! * **Walter** ([`crate::fit::walter::fit`]): the front-side parameters `alpha_r`, `alpha_t`,
//!   `eta_o`, `kd`, `ksr`, `kst`, `f0r`, and the fit's own `converged` flag.
//! * **Ward** ([`crate::fit::ward::fit`]), scored through the interpolated model's own `eval`
//!   (no tensor tree in between, so the numbers are the route's, not a tree resolution's):
//!   the total lobe count, the mean peak lobes per incident direction, and the mean and max of
//!   the per-incident lobe-fit `rel_rms` the route reports.
//!
//! Errors are [`crate::fit::metrics`]' `rel_rms`, `log_rms` and `hemi_abs_err_mean` (called
//! `hemi_err`), on a `grid × grid` Shirley-Chiu grid per hemisphere at the study's scoring
//! directions. The reference is the truth material when it is known; for measured data it is
//! the same method's fit of the unperturbed data ([`Reference::Refit`]), so the error then
//! says how far the perturbation moves the model, not how accurate the model is.
//!
//! A level is flagged unstable when any error or parameter has an IQR above half its median
//! ([`summary::unstable`]), when any seed's Walter fit reports non-convergence, or when a fit
//! fails outright. Trials run in parallel (rayon) over methods, levels and seeds; each trial
//! is a pure function of its seed.

pub mod perturb;
pub mod summary;

pub use perturb::{Kind, Perturbation};
pub use summary::{Stat, ABS_FLOOR, ERROR_FLOOR};

use crate::bsdf::measured::IncidentSet;
use crate::bsdf::{Angles, Bsdf, Dir, Hemisphere};
use crate::fit::clock::{timed, Clock};
use crate::fit::metrics;
use crate::fit::walter::synth::ScanPlan;
use crate::fit::walter::{self, FitOptions};
use crate::fit::ward::{self, WardOptions};
use crate::formats::material::Material;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A fitting method under study.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    Walter,
    Ward,
}

impl Method {
    pub const ALL: [Method; 2] = [Method::Walter, Method::Ward];
    pub fn as_str(self) -> &'static str {
        match self {
            Method::Walter => "walter",
            Method::Ward => "ward",
        }
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Method, String> {
        match s {
            "walter" => Ok(Method::Walter),
            "ward" => Ok(Method::Ward),
            _ => Err(format!("unknown method `{s}` (expected walter or ward)")),
        }
    }
}

/// What a quantity is: an error against the reference, a model parameter, or a summary of
/// the method's own report. Errors and parameters take part in the instability rule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    Error,
    Parameter,
    Summary,
}

/// The errors every method reports, in table order.
pub const ERRORS: [&str; 3] = ["rel_rms", "log_rms", "hemi_err"];
/// The Walter parameters reported (front side), in table order.
pub const WALTER_PARAMS: [&str; 7] = ["alpha_r", "alpha_t", "eta_o", "kd", "ksr", "kst", "f0r"];
/// The Ward summaries reported, in table order.
pub const WARD_SUMMARY: [&str; 4] = ["lobes", "peaks", "incident_rel_rms", "incident_rel_rms_max"];

/// The quantities of `method`, with their roles, in table order.
pub fn quantities(method: Method) -> Vec<(&'static str, Role)> {
    let mut q: Vec<(&'static str, Role)> = ERRORS.iter().map(|&n| (n, Role::Error)).collect();
    match method {
        Method::Walter => q.extend(WALTER_PARAMS.iter().map(|&n| (n, Role::Parameter))),
        // The lobe-fit errors are the route's own view of its fit: parameters of a kind.
        Method::Ward => q.extend(WARD_SUMMARY.iter().map(|&n| {
            (
                n,
                if n.starts_with("incident") {
                    Role::Parameter
                } else {
                    Role::Summary
                },
            )
        })),
    }
    q
}

/// What the study runs.
#[derive(Clone, Debug, Serialize)]
pub struct StudyOptions {
    pub methods: Vec<Method>,
    /// The levels of each perturbation kind (each kind is varied alone, the others neutral).
    pub levels: Vec<(Kind, Vec<f64>)>,
    /// Seeds per level (at least 5, so the quartiles of each level mean something).
    pub seeds: usize,
    /// Relative noise added in every trial of the non-noise kinds, so their seeds differ the
    /// way repeated measurements would (0 for measured data, which is noisy already).
    pub baseline_noise: f64,
    /// Metrics grid per hemisphere.
    pub grid: usize,
    #[serde(skip)]
    pub walter: FitOptions,
    #[serde(skip)]
    pub ward: WardOptions,
}

impl StudyOptions {
    /// The full study: noise 0, 1, 3, 5, 10%; incident 1/1, 1/2, 1/3; decimation 1, 2, 4;
    /// outliers 0, 0.5, 2%; blind cone 0, 5, 10 degrees; 5 seeds.
    pub fn full() -> StudyOptions {
        StudyOptions {
            methods: Method::ALL.to_vec(),
            levels: vec![
                (Kind::Noise, vec![0.0, 0.01, 0.03, 0.05, 0.10]),
                (Kind::Incident, vec![1.0, 2.0, 3.0]),
                (Kind::Decimate, vec![1.0, 2.0, 4.0]),
                (Kind::Outliers, vec![0.0, 0.005, 0.02]),
                (Kind::Blind, vec![0.0, 5.0, 10.0]),
            ],
            seeds: 5,
            baseline_noise: 0.02,
            grid: 16,
            walter: FitOptions {
                restarts: 3,
                ..FitOptions::default()
            },
            ward: WardOptions::default(),
        }
    }

    /// A smoke-test study: two levels per kind, 3 seeds, 2 restarts.
    pub fn quick() -> StudyOptions {
        StudyOptions {
            levels: vec![
                (Kind::Noise, vec![0.0, 0.05]),
                (Kind::Incident, vec![1.0, 2.0]),
                (Kind::Decimate, vec![1.0, 4.0]),
                (Kind::Outliers, vec![0.0, 0.02]),
                (Kind::Blind, vec![0.0, 10.0]),
            ],
            seeds: 3,
            grid: 12,
            walter: FitOptions {
                restarts: 2,
                grid_samples: 5_000,
                refine_samples: 10_000,
                ..FitOptions::default()
            },
            ..StudyOptions::full()
        }
    }
}

/// What the errors are measured against.
pub enum Reference<'a> {
    /// The true BSDF (a simulator material).
    Truth(&'a dyn Bsdf),
    /// Each method's own fit of the unperturbed base data.
    Refit,
}

/// Why a study could not run.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    #[error("no measured data")]
    NoData,
    #[error("no scoring directions")]
    NoDirections,
    #[error("--seeds must be at least 1")]
    NoSeeds,
    #[error(transparent)]
    Level(#[from] perturb::PerturbError),
    #[error("reference fit ({method}) of the unperturbed data failed: {why}")]
    ReferenceFit { method: Method, why: String },
}

/// One trial's outcome.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Trial {
    pub method: Method,
    pub kind: Kind,
    pub level: f64,
    pub seed: u64,
    /// Values in [`quantities`] order (NaN where not defined, e.g. the transmission
    /// roughness of a material that transmits nothing).
    pub values: Vec<f64>,
    /// The fit's own convergence verdict (the Ward route has none: always true).
    pub converged: bool,
    /// Why the fit or its scoring failed, if it did.
    pub failed: Option<String>,
    pub seconds: f64,
}

/// One quantity summarised over a level's seeds.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct QuantityStat {
    pub name: String,
    pub role: Role,
    pub stat: Option<Stat>,
    pub unstable: bool,
}

/// One (method, kind, level) row of the report.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Row {
    pub method: Method,
    pub kind: Kind,
    pub level: f64,
    pub label: String,
    pub trials: usize,
    pub failures: usize,
    pub nonconverged: usize,
    pub quantities: Vec<QuantityStat>,
    /// Why the level is unstable (empty if it is not): quantity names, `non-convergence`,
    /// `failures`.
    pub flags: Vec<String>,
    /// Median fit seconds (wall, while other trials share the cores).
    pub median_seconds: f64,
}

impl Row {
    pub fn unstable(&self) -> bool {
        !self.flags.is_empty()
    }
    pub fn get(&self, name: &str) -> Option<&QuantityStat> {
        self.quantities.iter().find(|q| q.name == name)
    }
}

/// A finished study.
#[derive(Clone, Debug, Serialize)]
pub struct Study {
    pub options: StudyOptions,
    pub reference: String,
    pub base_sets: usize,
    pub base_samples: usize,
    pub score_directions: Vec<Angles>,
    pub rows: Vec<Row>,
    pub trials: Vec<Trial>,
    pub seconds: f64,
}

/// Runs the study on `base` (the unperturbed scan), scoring at `score_at`. The study's and
/// each trial's seconds are measured by `clock`.
pub fn run(
    base: &[IncidentSet],
    reference: Reference<'_>,
    score_at: &[Dir],
    opts: &StudyOptions,
    clock: &dyn Clock,
) -> Result<Study, StudyError> {
    let start = clock.seconds();
    if base.iter().all(|s| s.samples.is_empty()) {
        return Err(StudyError::NoData);
    }
    if score_at.is_empty() {
        return Err(StudyError::NoDirections);
    }
    if opts.seeds == 0 {
        return Err(StudyError::NoSeeds);
    }
    for (kind, levels) in &opts.levels {
        for &level in levels {
            Perturbation { kind: *kind, level }.validate()?;
        }
    }
    // The references, one per method (the same truth for all when it is known).
    let refits: Vec<(Method, Box<dyn Bsdf>)> = match reference {
        Reference::Truth(_) => Vec::new(),
        Reference::Refit => opts
            .methods
            .par_iter()
            .map(|&m| {
                fit_model(m, base, opts, 1)
                    .map(|f| (m, f.model))
                    .map_err(|why| StudyError::ReferenceFit { method: m, why })
            })
            .collect::<Result<_, _>>()?,
    };
    // Refits come back in `opts.methods` order, so a method's index finds its reference.
    let refs: Vec<&dyn Bsdf> = match &reference {
        Reference::Truth(t) => opts.methods.iter().map(|_| *t).collect(),
        Reference::Refit => refits.iter().map(|(_, b)| b.as_ref()).collect(),
    };
    let mut jobs = Vec::new();
    for (mi, &m) in opts.methods.iter().enumerate() {
        for (kind, levels) in &opts.levels {
            for &level in levels {
                for s in 0..opts.seeds {
                    jobs.push((mi, m, Perturbation { kind: *kind, level }, s as u64 + 1));
                }
            }
        }
    }
    let trials: Vec<Trial> = jobs
        .par_iter()
        .map(|&(mi, m, p, seed)| {
            let (mut t, seconds) =
                timed(clock, || trial(base, refs[mi], score_at, opts, m, p, seed));
            t.seconds = seconds;
            t
        })
        .collect();
    let mut rows = Vec::new();
    for &m in &opts.methods {
        for (kind, levels) in &opts.levels {
            for &level in levels {
                let ts: Vec<&Trial> = trials
                    .iter()
                    .filter(|t| t.method == m && t.kind == *kind && t.level == level)
                    .collect();
                rows.push(summarise(m, *kind, level, &ts));
            }
        }
    }
    Ok(Study {
        options: opts.clone(),
        reference: match reference {
            Reference::Truth(t) => format!("truth: {}", t.describe()),
            Reference::Refit => "refit of the unperturbed data (per method)".into(),
        },
        base_sets: base.len(),
        base_samples: base.iter().map(|s| s.samples.len()).sum(),
        score_directions: score_at.iter().map(|d| d.angles()).collect(),
        rows,
        trials,
        seconds: clock.seconds() - start,
    })
}

/// A method's fit of one perturbed scan.
struct Fitted {
    model: Box<dyn Bsdf>,
    /// The non-error quantities, in [`quantities`] order after the errors.
    values: Vec<f64>,
    converged: bool,
}

/// Fits `sets` with `method`.
fn fit_model(
    method: Method,
    sets: &[IncidentSet],
    opts: &StudyOptions,
    seed: u64,
) -> Result<Fitted, String> {
    match method {
        Method::Walter => {
            let o = FitOptions {
                seed,
                ..opts.walter.clone()
            };
            let f = walter::fit(sets, &o).map_err(|e| e.to_string())?;
            let p = f.front.or(f.back);
            let vals = match p {
                None => vec![f64::NAN; WALTER_PARAMS.len()],
                Some(p) => {
                    // A lobe with no weight has no identifiable shape: leave it out rather
                    // than report an arbitrary roughness as "unstable".
                    let refl = if p.ksr > 1e-6 { 1.0 } else { f64::NAN };
                    let trans = if p.kst > 1e-6 { 1.0 } else { f64::NAN };
                    vec![
                        p.alpha_r * refl,
                        p.alpha_t * trans,
                        p.eta_o * trans,
                        p.kd,
                        p.ksr,
                        p.kst,
                        p.f0r * refl,
                    ]
                }
            };
            let converged = f.fit.converged;
            Ok(Fitted {
                model: Box::new(f.model()),
                values: vals,
                converged,
            })
        }
        Method::Ward => {
            let (m, r) = ward::fit(sets, &opts.ward).map_err(|e| e.to_string())?;
            let n = r.per_incident.len().max(1) as f64;
            let peaks = r.per_incident.iter().map(|x| x.peaks as f64).sum::<f64>() / n;
            let mean = r.per_incident.iter().map(|x| x.rel_rms).sum::<f64>() / n;
            let max = r.per_incident.iter().map(|x| x.rel_rms).fold(0.0, f64::max);
            Ok(Fitted {
                model: Box::new(m),
                values: vec![r.lobes as f64, peaks, mean, max],
                converged: true,
            })
        }
    }
}

/// One fit of one perturbed scan, scored; `seconds` is left 0 for the caller, which times it.
fn trial(
    base: &[IncidentSet],
    reference: &dyn Bsdf,
    score_at: &[Dir],
    opts: &StudyOptions,
    method: Method,
    p: Perturbation,
    seed: u64,
) -> Trial {
    let sets = perturb::apply(base, p, opts.baseline_noise, seed);
    let nq = quantities(method).len();
    let mut t = Trial {
        method,
        kind: p.kind,
        level: p.level,
        seed,
        values: vec![f64::NAN; nq],
        converged: true,
        failed: None,
        seconds: 0.0,
    };
    match fit_model(method, &sets, opts, seed) {
        Err(why) => t.failed = Some(why),
        Ok(f) => {
            t.converged = f.converged;
            match metrics::score(reference, f.model.as_ref(), score_at, opts.grid) {
                Ok(s) => {
                    t.values[..3].copy_from_slice(&[s.rel_rms, s.log_rms, s.hemi_abs_err_mean])
                }
                Err(e) => t.failed = Some(format!("scoring: {e}")),
            }
            t.values[3..].copy_from_slice(&f.values);
        }
    }
    t
}

/// Summarises one level's trials and applies the instability rule.
pub fn summarise(method: Method, kind: Kind, level: f64, trials: &[&Trial]) -> Row {
    let qs = quantities(method);
    let mut flags = Vec::new();
    let quantities = qs
        .iter()
        .enumerate()
        .map(|(k, &(name, role))| {
            let vals: Vec<f64> = trials
                .iter()
                .filter(|t| t.failed.is_none())
                .map(|t| t.values.get(k).copied().unwrap_or(f64::NAN))
                .collect();
            let stat = summary::stat(&vals);
            let floor = if role == Role::Error {
                ERROR_FLOOR
            } else {
                ABS_FLOOR
            };
            let unstable =
                role != Role::Summary && stat.as_ref().is_some_and(|s| summary::unstable(s, floor));
            if unstable {
                flags.push(name.to_string());
            }
            QuantityStat {
                name: name.into(),
                role,
                stat,
                unstable,
            }
        })
        .collect();
    let failures = trials.iter().filter(|t| t.failed.is_some()).count();
    let nonconverged = trials
        .iter()
        .filter(|t| t.failed.is_none() && !t.converged)
        .count();
    if nonconverged > 0 {
        flags.push("non-convergence".into());
    }
    if failures > 0 {
        flags.push("failures".into());
    }
    let secs: Vec<f64> = trials.iter().map(|t| t.seconds).collect();
    Row {
        method,
        kind,
        level,
        label: kind.label(level),
        trials: trials.len(),
        failures,
        nonconverged,
        quantities,
        flags,
        median_seconds: summary::stat(&secs).map_or(f64::NAN, |s| s.median),
    }
}

/// Whether a material's transmission is bent away from the undeviated direction in a way that
/// depends on azimuth (a redirecting lobe with a tilt, or a file of unknown make): such a
/// material needs incident directions at several azimuths.
pub fn is_anisotropic(m: &Material) -> bool {
    match m {
        Material::Walter(_) => false,
        Material::Lobe(l) => l.tilt_deg != 0.0,
        Material::Loaded(..) => true,
        Material::Sum(parts) => parts.iter().any(|(_, p)| is_anisotropic(p)),
    }
}

/// The refractive ratio that places the transmission peak patch: the first Walter part that
/// transmits, else 1 (thin sheets and lobes transmit undeviated).
fn patch_eta(m: &Material) -> f64 {
    match m {
        Material::Walter(w) => w
            .front
            .filter(|p| p.kst > 0.0)
            .map_or(1.0, |p| p.eta_o / p.eta_i),
        Material::Sum(parts) => parts
            .iter()
            .map(|(_, p)| patch_eta(p))
            .find(|&e| e != 1.0)
            .unwrap_or(1.0),
        _ => 1.0,
    }
}

/// The pgII-like plan a `--material` study scans with (front incidence; the hemispheres the
/// material scatters into).
///
/// Isotropic materials: theta 0, 15, ..., 75 at phi 0 (one azimuth, as a lab measures an
/// isotropic sample). Anisotropic ones: the normal plus theta 25 and 50 at phi 0, 90, 180,
/// 270. Detector paths 3 degrees apart (as the pgII), samples every 1 degree along them for
/// the isotropic plan and every 2 for the 9-direction anisotropic one (3 in quick mode; all
/// coarser than the instrument's 0.2 so that a study of ~900 fits runs in minutes), a
/// 3-degree dense patch at 0.25 degrees (0.5 quick) around the reflection and transmission
/// peaks, outgoing theta up to 85, no noise and no blind zone (the study adds both as
/// perturbations).
pub fn material_plan(m: &Material, quick: bool) -> ScanPlan {
    let aniso = is_anisotropic(m);
    let incident = if aniso {
        let mut v = vec![Angles::new(0.0, 0.0).dir()];
        for t in [25.0, 50.0] {
            for p in [0.0, 90.0, 180.0, 270.0] {
                v.push(Angles::new(t, p).dir());
            }
        }
        v
    } else {
        (0..6)
            .map(|k| Angles::new(15.0 * k as f64, 0.0).dir())
            .collect()
    };
    // A lab does not scan a hemisphere the material sends nothing into (an opaque paper's
    // transmission): the scan would be all zeros, which the Ward route rightly refuses.
    let normal = Angles::new(0.0, 0.0).dir();
    let hemispheres = [Hemisphere::Reflection, Hemisphere::Transmission]
        .into_iter()
        .filter(|&h| m.hemispherical(normal, h) > 1e-4)
        .collect();
    ScanPlan {
        incident,
        hemispheres,
        path_spacing_deg: 3.0,
        along_deg: match (quick, aniso) {
            (true, _) => 3.0,
            (false, true) => 2.0,
            (false, false) => 1.0,
        },
        peak_patch: Some((3.0, if quick { 0.5 } else { 0.25 })),
        patch_eta: patch_eta(m),
        blind_deg: 0.0,
        max_theta_deg: 85.0,
        noise: 0.0,
        seed: 1,
    }
}

/// Where a `--material` study scores: the measured incident directions and the midpoints
/// between them (theta 7.5 ... 67.5 for the isotropic plan; theta 37.5 at phi 45, 135, 225,
/// 315 for the anisotropic one), so dropping incident directions shows as interpolation error.
pub fn material_score_directions(plan: &ScanPlan) -> Vec<Dir> {
    let mut v = plan.incident.clone();
    let aniso = plan.incident.iter().any(|d| d.angles().phi.abs() > 1e-6);
    if aniso {
        for p in [45.0, 135.0, 225.0, 315.0] {
            v.push(Angles::new(37.5, p).dir());
        }
    } else {
        let mut th: Vec<f64> = plan.incident.iter().map(|d| d.angles().theta).collect();
        th.sort_by(|a, b| a.total_cmp(b));
        for w in th.windows(2) {
            v.push(Angles::new(0.5 * (w[0] + w[1]), 0.0).dir());
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trial_with(values: Vec<f64>, converged: bool) -> Trial {
        Trial {
            method: Method::Walter,
            kind: Kind::Noise,
            level: 0.05,
            seed: 1,
            values,
            converged,
            failed: None,
            seconds: 0.1,
        }
    }

    #[test]
    fn a_constructed_unstable_level_is_flagged() {
        let n = quantities(Method::Walter).len();
        // Stable: every quantity within 2% across seeds.
        let stable: Vec<Trial> = (0..5)
            .map(|s| trial_with(vec![0.1 * (1.0 + 0.005 * s as f64); n], true))
            .collect();
        let refs: Vec<&Trial> = stable.iter().collect();
        let row = summarise(Method::Walter, Kind::Noise, 0.05, &refs);
        assert!(!row.unstable(), "{:?}", row.flags);
        // alpha_t jumps between two minima on different seeds: IQR > median / 2.
        let mut jumpy = stable.clone();
        for (s, t) in jumpy.iter_mut().enumerate() {
            t.values[4] = if s % 2 == 0 { 0.05 } else { 0.4 };
        }
        let refs: Vec<&Trial> = jumpy.iter().collect();
        let row = summarise(Method::Walter, Kind::Noise, 0.05, &refs);
        assert_eq!(row.flags, vec!["alpha_t".to_string()]);
        assert!(row.get("alpha_t").is_some_and(|q| q.unstable));
        // One non-converged seed flags the level too, and is counted.
        let mut nc = stable.clone();
        nc[2].converged = false;
        let refs: Vec<&Trial> = nc.iter().collect();
        let row = summarise(Method::Walter, Kind::Noise, 0.05, &refs);
        assert_eq!((row.nonconverged, row.flags.len()), (1, 1));
        assert_eq!(row.flags[0], "non-convergence");
    }

    #[test]
    fn plans_follow_the_material() {
        let film = crate::formats::material::preset("redirecting-film").unwrap();
        let glass = crate::formats::material::preset("frosted-glass").unwrap();
        assert!(is_anisotropic(&film) && !is_anisotropic(&glass));
        assert_eq!(material_plan(&film, true).incident.len(), 9);
        let p = material_plan(&glass, false);
        assert_eq!(p.incident.len(), 6);
        assert!((p.patch_eta - 1.5).abs() < 1e-12);
        assert_eq!(material_score_directions(&p).len(), 11);
        assert_eq!(p.hemispheres.len(), 2);
        let paper = crate::formats::material::preset("diffuse-paper").unwrap();
        assert_eq!(
            material_plan(&paper, true).hemispheres,
            vec![Hemisphere::Reflection]
        );
    }
}
