//! The comparison itself, in the order it runs: check the options, fit each needed route once
//! on all data, build every candidate from those fits and score it against the truth, then refit
//! without held-out data and score every candidate's cells there, and finally the Pareto fronts.

use super::*;

/// Runs the comparison; `meter` measures each fit's and build's peak memory, `clock` its
/// seconds. `progress` receives a fraction in 0..1 and a stage name.
pub fn compare(
    input: &Input<'_>,
    opts: &CompareOptions,
    meter: &dyn Meter,
    clock: &dyn Clock,
    progress: &dyn Fn(f64, &str),
) -> Result<CompareOutcome, CompareError> {
    let sets = input.sets;
    check_options(sets, opts)?;
    let need = (
        opts.candidates.iter().any(|c| c.method() == Method::Walter),
        opts.candidates.iter().any(|c| c.method() == Method::Ward),
    );
    progress(0.0, "solid-angle weights");
    let weights = walter::weights_for(sets).map_err(|e| CompareError::Weights(e.to_string()))?;

    let mut failed: Vec<(String, String)> = Vec::new();
    let full = fit_on_all(
        sets,
        &weights,
        opts,
        need,
        meter,
        clock,
        progress,
        &mut failed,
    );
    let Built {
        mut rows,
        files,
        models,
    } = build_candidates(input, opts, &full, meter, clock, progress, &mut failed);
    if rows.is_empty() {
        return Err(CompareError::AllFailed(
            failed
                .iter()
                .map(|(a, b)| format!("{a}: {b}"))
                .collect::<Vec<_>>()
                .join("; "),
        ));
    }

    let specs: Vec<CandidateSpec> = rows.iter().filter_map(|r| r.label.parse().ok()).collect();
    let (info, held) = heldout_errors(sets, &weights, opts, need, &specs, progress);
    attach_heldout(&mut rows, held);
    let (pareto_time, pareto_storage) = pareto_fronts(&rows);
    progress(1.0, "done");
    Ok(CompareOutcome {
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

/// Options that make no comparison are refused before any work.
fn check_options(sets: &[IncidentSet], opts: &CompareOptions) -> Result<(), CompareError> {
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
    Ok(())
}

/// What a piece of work cost: seconds on `clock`, peak bytes on the meter.
#[derive(Clone, Copy, Default)]
struct Cost {
    seconds: f64,
    peak: Option<u64>,
}

/// Runs `f` once, timed and metered.
fn measured<T>(meter: &dyn Meter, clock: &dyn Clock, f: impl FnOnce() -> T) -> (Option<T>, Cost) {
    let mut f = Some(f);
    let mut out = None;
    let t = clock.seconds();
    let peak = meter.measure(&mut || {
        if let Some(f) = f.take() {
            out = Some(f());
        }
    });
    let seconds = clock.seconds() - t;
    (out, Cost { seconds, peak })
}

/// Each needed route fitted once on all data, with what the fit cost.
struct FullFits {
    walter: Option<WalterFit>,
    walter_cost: Cost,
    ward: Option<WardModel>,
    ward_cost: Cost,
}

/// Fits the routes the candidates need on all data; a route that fails is named in `failed`
/// and its candidates are skipped.
#[allow(clippy::too_many_arguments)]
fn fit_on_all(
    sets: &[IncidentSet],
    weights: &[Vec<f64>],
    opts: &CompareOptions,
    need: (bool, bool),
    meter: &dyn Meter,
    clock: &dyn Clock,
    progress: &dyn Fn(f64, &str),
    failed: &mut Vec<(String, String)>,
) -> FullFits {
    progress(0.05, "Walter fit");
    let (walter_fit, walter_cost) = if need.0 {
        measured(meter, clock, || {
            walter::fit_weighted(sets, weights, &opts.walter)
        })
    } else {
        (None, Cost::default())
    };
    let walter = match walter_fit {
        Some(Ok(f)) => Some(f),
        Some(Err(e)) => {
            failed.push(("walter".into(), e.to_string()));
            None
        }
        None => None,
    };
    progress(0.15, "Ward route");
    let (ward_fit, ward_cost) = if need.1 {
        let within = within_limit(sets, opts.max_theta_out);
        measured(meter, clock, || ward::fit(&within, &opts.ward))
    } else {
        (None, Cost::default())
    };
    let ward = match ward_fit {
        Some(Ok((m, _))) => Some(m),
        Some(Err(e)) => {
            failed.push(("ward".into(), e.to_string()));
            None
        }
        None => None,
    };
    FullFits {
        walter,
        walter_cost,
        ward,
        ward_cost,
    }
}

/// The candidates that could be built: rows, files and models in the same order.
struct Built {
    rows: Vec<Candidate>,
    files: Vec<(String, String)>,
    models: Vec<Box<dyn Bsdf>>,
}

/// Builds every candidate, one after another (each build is parallel inside), and scores each
/// against the truth when there is one.
fn build_candidates(
    input: &Input<'_>,
    opts: &CompareOptions,
    full: &FullFits,
    meter: &dyn Meter,
    clock: &dyn Clock,
    progress: &dyn Fn(f64, &str),
    failed: &mut Vec<(String, String)>,
) -> Built {
    let sets = input.sets;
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

    let mut out = Built {
        rows: Vec::new(),
        files: Vec::new(),
        models: Vec::new(),
    };
    let n = opts.candidates.len() as f64;
    for (k, &spec) in opts.candidates.iter().enumerate() {
        progress(0.2 + 0.4 * k as f64 / n, &format!("building {spec}"));
        let (built, cost) = measured(meter, clock, || {
            candidates::build(
                spec,
                full.walter.as_ref(),
                full.ward.as_ref(),
                &meta,
                &opts.units,
                opts.klems_strata,
            )
        });
        let built = match built {
            Some(Ok(b)) => b,
            Some(Err(e)) => {
                failed.push((spec.to_string(), e));
                continue;
            }
            None => continue,
        };
        let fit = match spec.method() {
            Method::Walter => full.walter_cost,
            Method::Ward => full.ward_cost,
        };
        let file = format!("models/{}", spec.file_name());
        let scored = Scored {
            input,
            opts,
            measured_dirs: &measured_dirs,
            comps: &comps,
        };
        out.rows.push(scored.row(spec, &built, &file, (fit, cost)));
        out.files.push((file, built.text));
        out.models.push(built.bsdf);
    }
    out
}

/// What every candidate's row is scored against: the truth (when there is one) at the
/// measured directions of each measured component, on the comparison's grid.
struct Scored<'a> {
    input: &'a Input<'a>,
    opts: &'a CompareOptions,
    measured_dirs: &'a [Dir],
    comps: &'a [Component],
}

impl Scored<'_> {
    /// The candidate's row: sizes, the fit's and the output's cost, the truth errors.
    fn row(
        &self,
        spec: CandidateSpec,
        built: &candidates::Built,
        file: &str,
        (fit, cost): (Cost, Cost),
    ) -> Candidate {
        let (bytes, gzip_bytes) = sizes(built.text.as_bytes());
        let mut per_incident = Vec::new();
        let truth_error = self.input.truth.as_ref().map(|(truth, _)| {
            let e = error::truth_errors(
                *truth,
                built.bsdf.as_ref(),
                self.measured_dirs,
                self.comps,
                self.opts.grid,
            );
            let s = error::summarise(&e);
            per_incident.extend(e);
            s
        });
        Candidate {
            label: spec.to_string(),
            method: spec.method(),
            format: spec.format().into(),
            resolution: spec.resolution(),
            file: file.to_string(),
            fit_seconds: fit.seconds,
            output_seconds: cost.seconds,
            seconds: fit.seconds + cost.seconds,
            peak_bytes: match (fit.peak, cost.peak) {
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
        }
    }
}

/// Held-out errors: the routes refitted without a random share of samples, and without each
/// left-out direction; every candidate's cells applied to those fits. Returns what was held
/// out (with the measurement's own noise level there) and each candidate's entries.
fn heldout_errors(
    sets: &[IncidentSet],
    weights: &[Vec<f64>],
    opts: &CompareOptions,
    need: (bool, bool),
    specs: &[CandidateSpec],
    progress: &dyn Fn(f64, &str),
) -> (HeldoutInfo, Vec<Vec<IncidentError>>) {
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
    let mut held: Vec<Vec<IncidentError>> = vec![Vec::new(); specs.len()];
    let at = HeldoutAt {
        sets,
        weights,
        min_cos,
    };
    let noise_entry = |j: usize, idx: Option<&[usize]>, kind: ErrorKind| {
        let m = noise_models[j].as_ref()?;
        let s = &sets[j];
        let sums = noise::sums(m, s, &weights[j], idx, min_cos);
        (sums.weight > 0.0).then(|| IncidentError::from_sums(s.incident, s.component, kind, sums))
    };

    progress(0.6, "held-out samples");
    let (train, idx) = heldout::split_samples(sets, opts.seed, opts.sample_fraction);
    let f = fit_routes(&train, None, opts, need);
    info.notes
        .extend(f.notes.iter().map(|n| format!("samples held out: {n}")));
    score_heldout(&f, specs, &at, Some(&idx), None, &mut held);
    let mut noise_entries: Vec<IncidentError> = (0..sets.len())
        .filter_map(|j| noise_entry(j, Some(&idx[j]), ErrorKind::Samples))
        .collect();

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
        score_heldout(&f, specs, &at, None, Some(d), &mut held);
        noise_entries.extend(
            (0..sets.len())
                .filter(|&j| sets[j].incident.angle_to(d) < 1e-6)
                .filter_map(|j| noise_entry(j, None, ErrorKind::Direction)),
        );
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
    (info, held)
}

/// Each candidate's held-out entries summarised into its row; the held-out error becomes the
/// headline where there is no truth.
fn attach_heldout(rows: &mut [Candidate], held: Vec<Vec<IncidentError>>) {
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
}

/// Labels on the Pareto front of headline rel_rms against seconds, and against bytes.
fn pareto_fronts(rows: &[Candidate]) -> (Vec<String>, Vec<String>) {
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
    (pareto_time, pareto_storage)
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
