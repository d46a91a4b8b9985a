//! What each job kind computes: the daemon's bridge from a queued job to the fitting core.
//!
//! Options are the flags of the matching `goniod fit` command in snake_case, the spelling of
//! every JSON key goniod reads or writes (`{"restarts": 8, "exclude_above": 80}` for
//! `--restarts 8 --exclude-above 80`). The flags' kebab-case spelling (`exclude-above`) is still
//! accepted, with a deprecation note ([`check_options`]). Options are checked when the job is
//! submitted, so a typo is a 422 naming the field (`options.restarts`), not a failed job. The
//! option structs derive `ToSchema`, so the OpenAPI document describes the keys the parser
//! accepts.

use super::worker::{JobError, JobInput, JobRunner, Progress};
use crate::bsdf::Bsdf;
use crate::fit::export::{tensor_tree_xml_reporting, TreeSpec};
use crate::fit::walter::{self, FitOptions, Objective};
use crate::formats::xml::Metadata;
use crate::store::NewModel;
use serde::de::DeserializeOwned;
use serde::Deserialize;
use std::time::Instant;
use utoipa::ToSchema;

/// The job kinds the API accepts.
pub const KINDS: [&str; 3] = ["walter", "ward", "compare"];

/// Options of a `walter` job: the flags of `goniod fit walter`.
#[derive(Clone, Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct WalterJobOptions {
    /// Leave out samples with outgoing theta above this, degrees, in (0, 90] (default 85).
    #[schema(exclusive_minimum = 0.0, maximum = 90.0)]
    pub exclude_above: Option<f64>,
    /// Multistart restarts, 1..=64 (default 4).
    #[schema(minimum = 1, maximum = 64)]
    pub restarts: Option<usize>,
    /// Seed of the multistart (default 1).
    pub seed: Option<u64>,
    /// Fit objective: `l2` (default), `log`, `cbrt` (as `goniod fit walter --objective`).
    #[schema(value_type = Option<String>)]
    pub objective: Option<Objective>,
    /// Refractive index of the incident medium (default 1.0), > 0.
    #[schema(exclusive_minimum = 0.0)]
    pub eta_i: Option<f64>,
    /// Keep samples the fit would reject as outliers (default false).
    pub keep_outliers: Option<bool>,
    /// Resolution (log2 cells per dimension) of the TensorTree3 the model carries, 3..=7
    /// (default 6).
    #[schema(minimum = 3, maximum = 7)]
    pub ttree_res: Option<u32>,
    /// Weigh samples by the detector's noise model too: `auto` (default: when a scan was
    /// imported from raw detector values), `on` or `off`, as `goniod fit walter
    /// --noise-weights`.
    pub noise_weights: Option<NoiseWeights>,
}

/// `noise_weights` of a Walter job.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum NoiseWeights {
    #[default]
    Auto,
    On,
    Off,
}

impl WalterJobOptions {
    /// Whether the fit of `input` weighs samples by the noise model.
    fn noise_weighted(&self, raw: bool) -> bool {
        match self.noise_weights.unwrap_or_default() {
            NoiseWeights::On => true,
            NoiseWeights::Off => false,
            NoiseWeights::Auto => raw,
        }
    }

    fn fit_options(&self) -> FitOptions {
        let d = FitOptions::default();
        FitOptions {
            exclude_above: self.exclude_above.unwrap_or(d.exclude_above),
            restarts: self.restarts.unwrap_or(d.restarts),
            seed: self.seed.unwrap_or(d.seed),
            objective: self.objective.unwrap_or(d.objective),
            eta_i: self.eta_i.unwrap_or(d.eta_i),
            reject_outliers: !self.keep_outliers.unwrap_or(false),
            ..d
        }
    }

    fn check(&self) -> Result<(), (String, String)> {
        if let Some(x) = self.exclude_above {
            if !(x.is_finite() && x > 0.0 && x <= 90.0) {
                return Err((
                    "options.exclude_above".into(),
                    "must be in (0, 90] degrees".into(),
                ));
            }
        }
        if let Some(r) = self.restarts {
            if r == 0 || r > 64 {
                return Err(("options.restarts".into(), "must be 1..=64".into()));
            }
        }
        if let Some(e) = self.eta_i {
            if !(e.is_finite() && e > 0.0) {
                return Err(("options.eta_i".into(), "must be > 0".into()));
            }
        }
        if let Some(g) = self.ttree_res {
            if !(3..=7).contains(&g) {
                return Err(("options.ttree_res".into(), "must be 3..=7".into()));
            }
        }
        Ok(())
    }
}

/// Options of a `ward` job: the flags of `goniod fit ward` (`rank`: "3" | "4" | "auto",
/// `resolution`: N | "auto", `symmetry`: I|Q|B|U|A, `prune`: radiance | none | error:REL).
#[derive(Clone, Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct WardJobOptions {
    /// Tensor-tree rank: 3 (isotropic), 4 (anisotropic) or `"auto"` (default: 3 when every
    /// component is isotropic).
    #[schema(schema_with = rank_schema)]
    pub rank: Option<serde_json::Value>,
    /// log2 cells per dimension, 1..=10 for rank 3 and 1..=8 otherwise (a rank-4 or `auto`
    /// tree), or `"auto"` (default 6).
    #[schema(schema_with = resolution_schema)]
    pub resolution: Option<serde_json::Value>,
    /// Symmetry as `pabopto2bsdf -s`: `I`, `Q`, `B`, `A`, or `U` (default: detected from the
    /// phi coverage).
    pub symmetry: Option<String>,
    /// Tree pruning: `radiance` (default), `none` or `error:REL`.
    pub prune: Option<String>,
}

/// An integer in `lo..=hi`, the same as text, `"auto"`, or null: what [`WardJobOptions::plan`]
/// reads for `rank` and `resolution`.
fn int_or_auto_schema(lo: i64, hi: i64, only: Option<&[i64]>) -> utoipa::openapi::schema::Schema {
    use utoipa::openapi::schema::{ObjectBuilder, OneOfBuilder, Type};
    let int = ObjectBuilder::new().schema_type(Type::Integer);
    let int = match only {
        Some(v) => int.enum_values(Some(v.to_vec())),
        None => int.minimum(Some(lo)).maximum(Some(hi)),
    };
    let digits: Vec<String> = match only {
        Some(v) => v.iter().map(|x| x.to_string()).collect(),
        None => (lo..=hi).map(|x| x.to_string()).collect(),
    };
    let text = ObjectBuilder::new()
        .schema_type(Type::String)
        .pattern(Some(format!("^\\s*(auto|{})\\s*$", digits.join("|"))));
    utoipa::openapi::schema::Schema::OneOf(
        OneOfBuilder::new()
            .item(int)
            .item(text)
            .item(ObjectBuilder::new().schema_type(Type::Null))
            .build(),
    )
}

fn rank_schema() -> utoipa::openapi::schema::Schema {
    int_or_auto_schema(3, 4, Some(&[3, 4]))
}

/// 1..=8: the bound for every rank but an explicit rank 3 (which goes to 10); a schema of
/// one field cannot see the other, so it states the bound that holds whatever the rank.
fn resolution_schema() -> utoipa::openapi::schema::Schema {
    int_or_auto_schema(
        1,
        crate::fit::ward::output::max_resolution(None) as i64,
        None,
    )
}

/// What a checked `ward` job will do.
struct WardPlan {
    rank: Option<u32>,
    resolution: Option<u32>,
    symmetry: Option<crate::fit::ward::Symmetry>,
    prune: crate::bsdf::ttree::Prune,
}

fn text_of(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::String(s) => s.trim().to_string(),
        other => other.to_string(),
    }
}

impl WardJobOptions {
    fn plan(&self) -> Result<WardPlan, (String, String)> {
        use crate::fit::ward::output;
        // The same parsers as `goniod fit ward`, so the two accept the same options.
        let rank = match self.rank.as_ref().map(text_of) {
            None => None,
            Some(t) => output::parse_rank(&t).map_err(|e| ("options.rank".to_string(), e))?,
        };
        let resolution = match self.resolution.as_ref().map(text_of) {
            None => Some(6),
            Some(t) => output::parse_resolution(&t, rank)
                .map_err(|e| ("options.resolution".to_string(), e))?,
        };
        let symmetry = match &self.symmetry {
            None => None,
            Some(s) => Some(
                crate::fit::ward::Symmetry::parse(s)
                    .map_err(|e| ("options.symmetry".to_string(), e.to_string()))?,
            )
            .flatten(),
        };
        let prune = match self.prune.as_deref() {
            None => crate::bsdf::ttree::Prune::Percentile(90.0),
            Some(p) => output::parse_prune(p).map_err(|e| ("options.prune".to_string(), e))?,
        };
        Ok(WardPlan {
            rank,
            resolution,
            symmetry,
            prune,
        })
    }
}

/// Options of a `compare` job: the flags of `goniod compare` (`candidates`: `all`, `quick` or
/// labels such as `"walter-params,ward-tt3-g5"`; `truth`: a simulator preset name, since the
/// daemon reads no client-named files; `map-incident`: `"THETA,PHI"`).
#[derive(Clone, Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CompareJobOptions {
    /// `all` (default), `quick`, or comma-separated labels (`"walter-params,ward-tt3-g5"`).
    pub candidates: Option<String>,
    /// Fewer restarts and candidates, for a first look (default false).
    pub quick: Option<bool>,
    /// Seed of the held-out split and the fits (default 1).
    pub seed: Option<u64>,
    /// Evaluation grid per dimension, 1..=128 (default 16).
    #[schema(minimum = 1, maximum = 128)]
    pub grid: Option<usize>,
    /// A simulator preset to score against (`frosted-glass`, ...).
    pub truth: Option<String>,
    /// The incident direction of `hemisphere_map.svg`, `"THETA,PHI"` in degrees.
    pub map_incident: Option<String>,
}

/// What a checked `compare` job will do.
struct ComparePlan {
    opts: crate::fit::compare::CompareOptions,
    truth: Option<(crate::formats::material::Material, String)>,
    map_incident: Option<crate::bsdf::Angles>,
}

impl CompareJobOptions {
    fn plan(&self) -> Result<ComparePlan, (String, String)> {
        use crate::fit::compare::candidates::CandidateSpec;
        use crate::fit::compare::CompareOptions;
        let quick = self.quick.unwrap_or(false);
        let mut opts = CompareOptions {
            seed: self.seed.unwrap_or(1),
            grid: self.grid.unwrap_or(16),
            ..CompareOptions::default()
        };
        opts.walter.seed = opts.seed;
        if !(1..=128).contains(&opts.grid) {
            return Err(("options.grid".into(), "must be 1..=128".into()));
        }
        opts.candidates = match (self.candidates.as_deref(), quick) {
            (None, true) => CandidateSpec::quick(),
            (None, false) => CandidateSpec::all(),
            (Some(list), _) => CandidateSpec::parse_list(list)
                .map_err(|e| ("options.candidates".to_string(), e))?,
        };
        if quick {
            opts.walter.restarts = 2;
            opts.klems_strata = 2;
        }
        let truth = match &self.truth {
            None => None,
            Some(name) => Some((
                crate::formats::material::preset(name)
                    .map_err(|e| ("options.truth".to_string(), e.to_string()))?,
                name.clone(),
            )),
        };
        let map_incident = match &self.map_incident {
            None => None,
            Some(s) => {
                let v: Vec<f64> = s
                    .split(',')
                    .map(|x| x.trim().parse::<f64>())
                    .collect::<Result<_, _>>()
                    .map_err(|_| bad_map(s))?;
                match v.as_slice() {
                    [t, p] if t.is_finite() && p.is_finite() => {
                        Some(crate::bsdf::Angles::new(*t, *p))
                    }
                    _ => return Err(bad_map(s)),
                }
            }
        };
        Ok(ComparePlan {
            opts,
            truth,
            map_incident,
        })
    }
}

fn bad_map(s: &str) -> (String, String) {
    (
        "options.map_incident".into(),
        format!("must be \"THETA,PHI\" in degrees, got {s:?}"),
    )
}

/// Checked job options: in canonical spelling, with a note for every deprecated key.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckedOptions {
    /// The options with every key in snake_case (what is stored with the job).
    pub options: serde_json::Value,
    /// One note per key given in the deprecated kebab-case spelling.
    pub deprecated: Vec<String>,
}

/// Rewrites the deprecated kebab-case keys of an options object (`exclude-above`) in snake_case
/// (`exclude_above`), noting each; a key given in both spellings is refused.
fn canonical(options: &serde_json::Value) -> Result<CheckedOptions, (String, String)> {
    let Some(map) = options.as_object() else {
        return Err(("options".into(), "must be a JSON object".into()));
    };
    let mut out = serde_json::Map::new();
    let mut deprecated = Vec::new();
    for (key, value) in map {
        let snake = key.replace('-', "_");
        if snake != *key {
            if map.contains_key(&snake) {
                return Err((
                    format!("options.{snake}"),
                    format!("given twice, as `{snake}` and as `{key}`"),
                ));
            }
            deprecated.push(format!(
                "option `{key}` is deprecated: write `{snake}` (JSON keys are snake_case)"
            ));
        }
        out.insert(snake, value.clone());
    }
    Ok(CheckedOptions {
        options: serde_json::Value::Object(out),
        deprecated,
    })
}

/// Deserialises canonical options, the error naming the leaf field (`options.restarts`). An
/// unknown key is the containing object's problem (`options`, as JSON Schema's
/// `additionalProperties` puts it); the message names the key.
fn parse<T: DeserializeOwned>(options: &serde_json::Value) -> Result<T, (String, String)> {
    serde_path_to_error::deserialize(options).map_err(|e| {
        let mut segments: Vec<String> = e.path().iter().map(|s| s.to_string()).collect();
        let message = e.into_inner().to_string();
        if message.starts_with("unknown field") {
            segments.pop();
        }
        let mut field = "options".to_string();
        for seg in segments.iter().filter(|s| !s.is_empty() && *s != "?") {
            if !seg.starts_with('[') {
                field.push('.');
            }
            field.push_str(seg);
        }
        (field, message)
    })
}

/// Checks a job's kind and options before it is queued; `Err((field, message))`.
pub fn validate_options(kind: &str, options: &serde_json::Value) -> Result<(), (String, String)> {
    check_options(kind, options).map(|_| ())
}

/// As [`validate_options`], returning the options to store (snake_case) and the deprecation
/// notes for the caller to log and pass on.
pub fn check_options(
    kind: &str,
    options: &serde_json::Value,
) -> Result<CheckedOptions, (String, String)> {
    let checked = canonical(options)?;
    let o = &checked.options;
    match kind {
        "walter" => parse::<WalterJobOptions>(o)?.check()?,
        "ward" => parse::<WardJobOptions>(o)?.plan().map(|_| ())?,
        "compare" => parse::<CompareJobOptions>(o)?.plan().map(|_| ())?,
        other => {
            return Err((
                "kind".into(),
                format!("unknown job kind {other:?}; expected one of {KINDS:?}"),
            ))
        }
    }
    Ok(checked)
}

/// Options of a queued job as the worker reads them (stored rows may predate snake_case).
fn job_options<T: DeserializeOwned>(input: &JobInput) -> Result<T, JobError> {
    canonical(&input.options)
        .and_then(|c| parse(&c.options))
        .map_err(|(f, m)| JobError::permanent(format!("{f}: {m}")))
}

/// Runs jobs with goniod's own fitting routes.
#[derive(Clone, Debug, Default)]
pub struct FitRunner {
    pub config_hash: Option<String>,
}

impl FitRunner {
    fn walter(&self, input: &JobInput, progress: &Progress<'_>) -> Result<NewModel, JobError> {
        let opts: WalterJobOptions = job_options(input)?;
        let started = Instant::now();
        progress(0.0, "preparing", "");
        let weighted = opts.noise_weighted(input.raw);
        let fit_opts = FitOptions {
            noise: if weighted {
                walter::NoiseWeighting::Model {
                    floor: None,
                    relative: None,
                }
            } else {
                walter::NoiseWeighting::Off
            },
            ..opts.fit_options()
        };
        let walter_error = |e: walter::FitError| JobError::permanent(format!("Walter fit: {e}"));
        // `walter::fit` in its two steps, so the job can say which one it is in.
        let weights = walter::weights_for(&input.sets).map_err(walter_error)?;
        // Timed as `walter::fit_weighted` times it: preparation and fit, not the weights.
        let fit_started = Instant::now();
        let mut prepared =
            walter::Prepared::new(&input.sets, &weights, &fit_opts).map_err(walter_error)?;
        progress(0.1, "fitting", &format!("{} samples", prepared.samples()));
        let mut fit = prepared.fit();
        fit.fit.seconds = fit_started.elapsed().as_secs_f64();
        let model = fit.model();
        let mut params_file = fit.params_file();
        if input.units == crate::formats::pabopto::calibration::RELATIVE_UNITS {
            params_file.units = Some(input.units.clone());
        }
        let params = serde_json::to_string_pretty(&params_file)
            .map_err(|e| JobError::permanent(e.to_string()))?;
        let meta = Metadata {
            name: input
                .sets
                .first()
                .and_then(|s| s.label.clone())
                .unwrap_or_default(),
            ..Metadata::default()
        }
        .with_units(&input.units);
        let xml = tensor_tree_xml_reporting(
            &model as &dyn Bsdf,
            &TreeSpec::radiance(3, opts.ttree_res.unwrap_or(6)),
            &meta,
            &|k, n| {
                progress(
                    0.7 + 0.28 * k as f64 / n.max(1) as f64,
                    "tree",
                    &format!("{k} of {n} components"),
                )
            },
        )
        .map(|doc| crate::formats::xml::to_string(&doc))
        .map_err(|e| JobError::permanent(e.to_string()))?;
        let summary = serde_json::json!({
            "components": model.components().iter().map(|c| c.name()).collect::<Vec<_>>(),
            "converged": fit.fit.converged,
            "warnings": fit.fit.warnings,
        });
        let metrics = serde_json::json!({
            "objective": fit.fit.objective,
            "metric": fit.fit.metric,
            "per_incident": fit.fit.per_incident,
        });
        Ok(NewModel {
            kind: "walter".into(),
            scan_ids: input.job.scan_ids.clone(),
            params_json: Some(params),
            summary_json: Some(summary.to_string()),
            xml: Some(xml.into_bytes()),
            metrics_json: Some(metrics.to_string()),
            seconds: Some(started.elapsed().as_secs_f64()),
            config_hash: self.config_hash.clone(),
            units: Some(input.units.clone()),
        })
    }
}

impl FitRunner {
    fn ward(&self, input: &JobInput, progress: &Progress<'_>) -> Result<NewModel, JobError> {
        use crate::fit::ward::{self, output, WardOptions};
        let opts: WardJobOptions = job_options(input)?;
        let plan = opts
            .plan()
            .map_err(|(f, m)| JobError::permanent(format!("{f}: {m}")))?;
        let started = Instant::now();
        let wopts = WardOptions {
            symmetry: plan.symmetry,
            ..WardOptions::default()
        };
        // Lobes and transport of each component in turn take the first 40 % (lobes three
        // quarters of a component's share), the tree the rest: it is the slow part at rank 4
        // (`docs/benchmarks.md`, Ward route).
        let (model, report) = ward::fit_reporting(
            &input.sets,
            &wopts,
            &crate::clock::WallClock::new(),
            &|stage, (c, n_c), k, n| {
                let within = match stage {
                    "lobes" => 0.75 * k as f64 / n.max(1) as f64,
                    _ => 0.75,
                };
                let f = 0.4 * (c as f64 + within) / n_c.max(1) as f64;
                let detail = match stage {
                    "lobes" => format!("{k} of {n} incidences, component {} of {n_c}", c + 1),
                    _ => format!("component {} of {n_c}", c + 1),
                };
                progress(f, stage, &detail)
            },
        )
        .map_err(|e| JobError::permanent(format!("Ward route: {e}")))?;
        let rank = plan.rank.unwrap_or_else(|| output::auto_rank(&model));
        let (resolution, note) = match plan.resolution {
            Some(n) => (n, format!("resolution {n} (given)")),
            None => output::auto_resolution(&model, rank),
        };
        let meta = ward_metadata(input, &report, rank, resolution);
        let doc = tensor_tree_xml_reporting(
            &model,
            &TreeSpec::cells(rank, resolution, plan.prune),
            &meta,
            &|k, n| {
                progress(
                    0.4 + 0.58 * k as f64 / n.max(1) as f64,
                    "tree",
                    &format!("{k} of {n} components, rank {rank}, -g {resolution}"),
                )
            },
        )
        .map_err(|e| JobError::permanent(format!("tensor tree: {e}")))?;
        let xml = crate::formats::xml::to_string(&doc);
        let summary = serde_json::json!({
            "rank": rank,
            "resolution": resolution,
            "resolution_note": note,
            "lobes": report.lobes,
            "edges": report.edges,
            "xml_bytes": xml.len(),
            "seconds": {
                "lobes": report.seconds_lobes,
                "mesh": report.seconds_mesh,
                "transport": report.seconds_transport,
                "total": started.elapsed().as_secs_f64(),
            },
            "meshes": report.meshes,
        });
        let metrics = serde_json::json!({ "per_incident": report.per_incident });
        Ok(NewModel {
            kind: "ward".into(),
            scan_ids: input.job.scan_ids.clone(),
            params_json: None,
            summary_json: Some(summary.to_string()),
            xml: Some(xml.into_bytes()),
            metrics_json: Some(metrics.to_string()),
            seconds: Some(started.elapsed().as_secs_f64()),
            config_hash: self.config_hash.clone(),
            units: Some(input.units.clone()),
        })
    }
}

/// The Ward job's XML metadata: the scans' material label and how the model was made.
fn ward_metadata(
    input: &JobInput,
    report: &crate::fit::ward::FitReport,
    rank: u32,
    resolution: u32,
) -> Metadata {
    Metadata {
        name: input
            .sets
            .first()
            .and_then(|s| s.label.clone())
            .unwrap_or_default(),
        manufacturer: "goniod".into(),
        comment: Some(format!(
            "goniod {} Ward route: {} lobes, {} edges, rank {rank}, -g {resolution}",
            crate::VERSION,
            report.lobes,
            report.edges
        )),
        ..Metadata::default()
    }
    .with_units(&input.units)
}

impl FitRunner {
    /// Every candidate of `goniod compare` on the job's scans. The model row keeps the most
    /// accurate XML candidate (`/api/models/{id}/xml`), `candidates.json` as its summary, and
    /// the report files (tables, charts and every candidate's model file under `models/`) for
    /// `GET /api/jobs/{id}/report/{file}` (migration 0004 moves them to `report_files`).
    fn compare(&self, input: &JobInput, progress: &Progress<'_>) -> Result<NewModel, JobError> {
        use crate::fit::compare::{self, map, Input};
        let opts: CompareJobOptions = job_options(input)?;
        let plan = opts
            .plan()
            .map_err(|(f, m)| JobError::permanent(format!("{f}: {m}")))?;
        let started = Instant::now();
        let inp = Input {
            sets: &input.sets,
            truth: plan
                .truth
                .as_ref()
                .map(|(m, n)| (m as &dyn Bsdf, n.clone())),
            material: input.sets.first().and_then(|s| s.label.clone()),
            stored_blob_bytes: None,
        };
        let copts = compare::CompareOptions {
            units: input.units.clone(),
            ..plan.opts.clone()
        };
        let outcome = compare::compare(
            &inp,
            &copts,
            &crate::memory::AllocMeter,
            &crate::clock::WallClock::new(),
            &|f, stage| progress(0.95 * f, stage, ""),
        )
        .map_err(|e| JobError::permanent(format!("comparison: {e}")))?;
        progress(0.95, "report", "");
        let hemi = map::best_map(&input.sets, &outcome, plan.map_incident, 40);
        let files = crate::report::report_files(&outcome.comparison, hemi.as_ref())
            .map_err(|e| JobError::permanent(format!("report: {e}")))?;
        let c = &outcome.comparison;
        let xml = c
            .candidates
            .iter()
            .zip(&outcome.files)
            .filter(|(_, (name, _))| name.ends_with(".xml"))
            .min_by(|a, b| a.0.error.rel_rms.total_cmp(&b.0.error.rel_rms))
            .map(|(r, (_, text))| (r.label.clone(), text.clone().into_bytes()));
        let summary = serde_json::to_string(c).map_err(|e| JobError::permanent(e.to_string()))?;
        // The candidates' own files (`models/<label>.xml`, `.json`) go with the report, under
        // the names the candidate table gives them, so each one can be downloaded.
        let report: serde_json::Map<String, serde_json::Value> = files
            .into_iter()
            .chain(outcome.files.iter().cloned())
            .map(|(n, t)| (n, serde_json::Value::String(t)))
            .collect();
        let metrics = serde_json::json!({
            "xml_candidate": xml.as_ref().map(|x| x.0.clone()),
            "report_files": report,
        });
        Ok(NewModel {
            kind: "compare".into(),
            scan_ids: input.job.scan_ids.clone(),
            params_json: None,
            summary_json: Some(summary),
            xml: xml.map(|x| x.1),
            metrics_json: Some(metrics.to_string()),
            seconds: Some(started.elapsed().as_secs_f64()),
            config_hash: self.config_hash.clone(),
            units: Some(input.units.clone()),
        })
    }
}

impl JobRunner for FitRunner {
    fn compute(&self, input: &JobInput, progress: &Progress<'_>) -> Result<NewModel, JobError> {
        match input.job.kind.as_str() {
            "walter" => self.walter(input, progress),
            "ward" => self.ward(input, progress),
            "compare" => self.compare(input, progress),
            other => Err(JobError::permanent(format!("unknown job kind {other:?}"))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every progress report of one job run, in order.
    fn run_recorded(kind: &str, options: serde_json::Value) -> Vec<(f64, String, String)> {
        use crate::bsdf::walter::{WalterModel, WalterParams};
        use crate::bsdf::Angles;
        use crate::fit::walter::synth;
        let truth = WalterModel {
            front: Some(WalterParams {
                kd: 0.1,
                ksr: 0.8,
                f0r: 0.05,
                alpha_r: 0.2,
                kst: 0.6,
                eta_i: 1.0,
                eta_o: 1.5,
                f0t: 0.04,
                alpha_t: 0.25,
            }),
            back: None,
        };
        let plan = synth::ScanPlan {
            incident: [0.0, 20.0, 40.0, 60.0]
                .iter()
                .map(|&t| Angles::new(t, 0.0).dir())
                .collect(),
            path_spacing_deg: 6.0,
            along_deg: 1.0,
            peak_patch: None,
            ..synth::ScanPlan::default()
        };
        let sets = synth::scan(&truth, &plan).sets;
        let input = JobInput {
            job: crate::store::JobRecord {
                id: 1,
                kind: kind.into(),
                scan_ids: vec![1],
                options_json: options.to_string(),
                state: "running".into(),
                lease_owner: None,
                lease_token: 1,
                attempts: 1,
                last_error: None,
                progress_json: None,
                model_id: None,
            },
            options,
            sets,
            units: "1/sr".into(),
            raw: false,
        };
        let seen = std::sync::Mutex::new(Vec::new());
        FitRunner::default()
            .compute(&input, &|f, stage, detail| {
                seen.lock()
                    .unwrap()
                    .push((f, stage.to_string(), detail.to_string()))
            })
            .unwrap();
        seen.into_inner().unwrap()
    }

    /// The stages in the order they come (a run of reports of one stage counted once), and
    /// that the fraction never goes back.
    fn stages_in_order(seen: &[(f64, String, String)]) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for w in seen.windows(2) {
            assert!(w[1].0 >= w[0].0, "fraction went back: {w:?}");
        }
        for (f, stage, _) in seen {
            assert!((0.0..=1.0).contains(f), "{f}");
            if out.last() != Some(stage) {
                out.push(stage.clone());
            }
        }
        out
    }

    #[test]
    fn walter_and_ward_jobs_report_their_stages_in_order() {
        let seen = run_recorded("walter", serde_json::json!({"restarts": 1, "ttree_res": 3}));
        assert_eq!(
            stages_in_order(&seen),
            ["preparing", "fitting", "tree"],
            "{seen:?}"
        );
        // The tree counts its components: front reflection and transmission.
        let tree: Vec<&str> = seen
            .iter()
            .filter(|s| s.1 == "tree")
            .map(|s| s.2.as_str())
            .collect();
        assert_eq!(
            tree,
            [
                "0 of 2 components",
                "1 of 2 components",
                "2 of 2 components"
            ]
        );

        let seen = run_recorded("ward", serde_json::json!({"rank": 3, "resolution": 3}));
        // Reflection, then transmission: each component's lobes and transport, then the trees.
        assert_eq!(
            stages_in_order(&seen),
            ["lobes", "transport", "lobes", "transport", "tree"],
            "{seen:?}"
        );
        // The lobes count the component's measured sets up, one report each (and one at 0).
        let lobes: Vec<&str> = seen
            .iter()
            .filter(|s| s.1 == "lobes")
            .map(|s| s.2.as_str())
            .collect();
        assert_eq!(
            lobes[..5],
            [
                "0 of 4 incidences, component 1 of 2",
                "1 of 4 incidences, component 1 of 2",
                "2 of 4 incidences, component 1 of 2",
                "3 of 4 incidences, component 1 of 2",
                "4 of 4 incidences, component 1 of 2"
            ]
        );
        assert_eq!(lobes.len(), 10, "{lobes:?}");
        assert!(seen.last().is_some_and(|s| s.0 > 0.9), "{seen:?}");
    }

    #[test]
    fn options_are_checked_with_cli_names() {
        assert!(validate_options("walter", &serde_json::json!({})).is_ok());
        assert!(validate_options(
            "walter",
            &serde_json::json!({"restarts": 8, "exclude_above": 80})
        )
        .is_ok());
        let e = validate_options("walter", &serde_json::json!({"restart": 8})).unwrap_err();
        assert!(e.1.contains("restart"), "{e:?}");
        let e = validate_options("walter", &serde_json::json!({"restarts": 0})).unwrap_err();
        assert_eq!(e.0, "options.restarts");
        assert!(validate_options(
            "ward",
            &serde_json::json!({"rank": 3, "resolution": "auto", "prune": "error:0.05"})
        )
        .is_ok());
        let e = validate_options("ward", &serde_json::json!({"rank": 5})).unwrap_err();
        assert_eq!(e.0, "options.rank");
        assert!(validate_options("compare", &serde_json::json!({"quick": true})).is_ok());
        assert!(validate_options(
            "compare",
            &serde_json::json!({"candidates": "walter-params,ward-tt3-g4", "truth": "frosted-glass"})
        )
        .is_ok());
        let e = validate_options("compare", &serde_json::json!({"candidates": "ward-tt9-g1"}))
            .unwrap_err();
        assert_eq!(e.0, "options.candidates");
        let e = validate_options("compare", &serde_json::json!({"truth": "velvet"})).unwrap_err();
        assert_eq!(e.0, "options.truth");
        let e =
            validate_options("compare", &serde_json::json!({"map-incident": "30"})).unwrap_err();
        assert_eq!(e.0, "options.map_incident");
        let e = validate_options("fancy", &serde_json::json!({})).unwrap_err();
        assert_eq!(e.0, "kind");
        assert!(validate_options("walter", &serde_json::json!([1])).is_err());
    }

    #[test]
    fn kebab_case_keys_are_accepted_with_a_deprecation_note() {
        let c = check_options(
            "walter",
            &serde_json::json!({"ttree-res": 4, "restarts": 2}),
        )
        .unwrap();
        assert_eq!(
            c.options,
            serde_json::json!({"ttree_res": 4, "restarts": 2})
        );
        assert_eq!(c.deprecated.len(), 1);
        assert!(
            c.deprecated[0].contains("`ttree_res`"),
            "{:?}",
            c.deprecated
        );
        let c = check_options("compare", &serde_json::json!({"quick": true})).unwrap();
        assert!(c.deprecated.is_empty());
        let e =
            check_options("walter", &serde_json::json!({"eta-i": 1.5, "eta_i": 1.5})).unwrap_err();
        assert_eq!(e.0, "options.eta_i");
        let e = check_options("walter", &serde_json::json!({"exclude-above": 95})).unwrap_err();
        assert_eq!(e.0, "options.exclude_above");
    }

    #[test]
    fn type_errors_name_the_leaf_field() {
        let e = validate_options("walter", &serde_json::json!({"restarts": "many"})).unwrap_err();
        assert_eq!(e.0, "options.restarts", "{e:?}");
        assert!(e.1.contains("invalid type"), "{e:?}");
        let e = validate_options("compare", &serde_json::json!({"quick": 1})).unwrap_err();
        assert_eq!(e.0, "options.quick", "{e:?}");
        let e = validate_options("walter", &serde_json::json!({"restart": 3})).unwrap_err();
        assert_eq!(e.0, "options", "{e:?}");
        assert!(e.1.contains("`restart`"), "{e:?}");
    }
}
