//! `goniod stability (--material NAME | FILES...) --out DIR`: the stability study. The
//! numerics are in `goniod::fit::stability`; this file reads inputs, generates the
//! `--material` scan, and writes DIR/stability.{csv,md,json} and one SVG per method and
//! perturbation kind.

use anyhow::{bail, Context, Result};
use goniod::bsdf::measured::IncidentSet;
use goniod::bsdf::Dir;
use goniod::fit::stability::{
    self, material_plan, material_score_directions, Kind, Method, Reference, Role, Row, Study,
    StudyOptions,
};
use goniod::fit::walter::synth;
use goniod::report::stability_charts::{error_chart, parameter_chart};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// A simulator preset (frosted-glass, clear-glass, diffuse-paper, mirror,
    /// redirecting-film) or a material file: the base scan is generated from its truth with
    /// a pgII-like plan, and errors are measured against the truth.
    #[arg(long, conflicts_with = "files")]
    pub material: Option<PathBuf>,
    /// Measured pab-opto files instead: the perturbations are applied to them and errors are
    /// measured against each method's fit of the unperturbed files.
    pub files: Vec<PathBuf>,
    /// Output directory (created).
    #[arg(long)]
    pub out: PathBuf,
    /// Seeds per level (default 5; 3 with --quick).
    #[arg(long)]
    pub seeds: Option<usize>,
    /// Two levels per kind, a coarser scan and cheaper fits: a smoke test in seconds.
    #[arg(long)]
    pub quick: bool,
    /// Methods to study, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "walter,ward")]
    pub methods: Vec<Method>,
    /// Apply pab-opto's 180-degree flip when reading FILES.
    #[arg(long)]
    pub flip: bool,
    #[command(flatten)]
    pub calibration: super::calibration_args::CalibrationArgs,
}

pub fn run(args: Args) -> Result<()> {
    let mut opts = if args.quick {
        StudyOptions::quick()
    } else {
        StudyOptions::full()
    };
    if let Some(n) = args.seeds {
        if n == 0 {
            bail!("--seeds must be at least 1");
        }
        opts.seeds = n;
    }
    opts.methods = args.methods.clone();
    let mut ticker = super::progress::Progress::spinner("stability", "fitting under perturbations");
    let (study, title) = match (&args.material, args.files.is_empty()) {
        (Some(m), true) => {
            let name = m.display().to_string();
            (study_material(&name, &opts, args.quick)?, name)
        }
        (None, false) => {
            let read = args.calibration.resolve(args.flip)?.read(&args.files)?;
            let (sets, units) = (read.sets, read.units);
            // Raw exports: the Walter fits weigh samples by the noise model, as `fit walter`
            // and `compare` do (`--noise-weights`).
            opts.walter.noise = read.noise;
            let unit_note = if units == goniod::formats::pabopto::calibration::RELATIVE_UNITS {
                format!(", {units}")
            } else {
                String::new()
            };
            (
                study_files(&sets, &opts)?,
                format!("{} files{unit_note}", args.files.len()),
            )
        }
        (Some(_), false) => bail!("give either --material or FILES, not both"),
        (None, true) => bail!("give --material NAME or measured FILES"),
    };
    ticker.finish();
    let written = write_report(&study, &args.out, &title)?;
    println!(
        "stability study of {title}: {} trials in {:.1} s; {} of {} levels unstable",
        study.trials.len(),
        study.seconds,
        study.rows.iter().filter(|r| r.unstable()).count(),
        study.rows.len()
    );
    for p in written {
        println!("wrote {}", p.display());
    }
    Ok(())
}

/// The study of a material (preset name or file): a synthetic pgII-like scan of its truth
/// ([`material_plan`]), errors against the truth.
pub fn study_material(name: &str, opts: &StudyOptions, quick: bool) -> Result<Study> {
    let truth = super::load_material(Path::new(name))?;
    let plan = material_plan(&truth, quick);
    let base = synth::scan(&truth, &plan).sets;
    let at = material_score_directions(&plan);
    Ok(stability::run(
        &base,
        Reference::Truth(&truth),
        &at,
        opts,
        &goniod::clock::WallClock::new(),
    )?)
}

/// The study of measured data: errors against each method's refit of the unperturbed data,
/// scored at the measured incident directions, with no extra baseline noise.
pub fn study_files(sets: &[IncidentSet], opts: &StudyOptions) -> Result<Study> {
    let at: Vec<Dir> = stability::perturb::incident_directions(sets)
        .into_iter()
        .filter(|d| d.z() != 0.0)
        .collect();
    let opts = StudyOptions {
        baseline_noise: 0.0,
        ..opts.clone()
    };
    Ok(stability::run(
        sets,
        Reference::Refit,
        &at,
        &opts,
        &goniod::clock::WallClock::new(),
    )?)
}

/// The chart file of a method and kind, relative to the output directory.
pub fn chart_name(method: Method, kind: Kind) -> String {
    format!("{method}-{kind}.svg")
}

/// The parameter chart file of a method and kind.
pub fn parameter_chart_name(method: Method, kind: Kind) -> String {
    format!("{method}-{kind}-parameters.svg")
}

/// Writes stability.csv, stability.md, stability.json and the SVG charts into `out`.
pub fn write_report(study: &Study, out: &Path, title: &str) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut written = Vec::new();
    let mut put = |name: &str, text: &str| -> Result<()> {
        let p = out.join(name);
        std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))?;
        written.push(p);
        Ok(())
    };
    put("stability.csv", &csv(study))?;
    // For people: angles at 0.001 degree, other figures at nine significant digits.
    put(
        "stability.json",
        &super::report_json(study).context("serialising the study")?,
    )?;
    for &m in &study.options.methods {
        for (kind, _) in &study.options.levels {
            let svg = error_chart(&study.rows, m, *kind, title)?;
            put(&chart_name(m, *kind), &svg)?;
            let svg = parameter_chart(&study.rows, m, *kind, title)?;
            put(&parameter_chart_name(m, *kind), &svg)?;
        }
    }
    put("stability.md", &markdown(study, title))?;
    Ok(written)
}

/// Three significant figures, scientific notation outside 0.01..1000.
pub fn sig(x: f64) -> String {
    if !x.is_finite() {
        return "-".into();
    }
    if x == 0.0 {
        return "0".into();
    }
    let a = x.abs();
    if (0.01..1000.0).contains(&a) {
        let d = (2 - a.log10().floor() as i32).max(0) as usize;
        format!("{x:.d$}")
    } else {
        format!("{x:.2e}")
    }
}

fn csv(study: &Study) -> String {
    let mut s = String::from(
        "method,perturbation,level,label,quantity,role,median,q1,q3,iqr,n,unstable,trials,failures,nonconverged,level_unstable\n",
    );
    for r in &study.rows {
        for q in &r.quantities {
            let (m, q1, q3, iqr, n) = q
                .stat
                .map_or((f64::NAN, f64::NAN, f64::NAN, f64::NAN, 0), |s| {
                    (s.median, s.q1, s.q3, s.iqr, s.n)
                });
            let num = |x: f64| {
                if x.is_finite() {
                    format!("{x}")
                } else {
                    String::new()
                }
            };
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                r.method,
                r.kind,
                r.level,
                r.label,
                q.name,
                match q.role {
                    Role::Error => "error",
                    Role::Parameter => "parameter",
                    Role::Summary => "summary",
                },
                num(m),
                num(q1),
                num(q3),
                num(iqr),
                n,
                q.unstable,
                r.trials,
                r.failures,
                r.nonconverged,
                r.unstable()
            );
        }
    }
    s
}

fn cell(r: &Row, name: &str) -> String {
    match r.get(name) {
        Some(q) => match q.stat {
            Some(s) => {
                let t = format!("{} ({})", sig(s.median), sig(s.iqr));
                if q.unstable {
                    format!("**{t}**")
                } else {
                    t
                }
            }
            None => "-".into(),
        },
        None => "-".into(),
    }
}

/// The markdown report: what was run, one table per method, the charts.
pub fn markdown(study: &Study, title: &str) -> String {
    let o = &study.options;
    let mut s = format!("# Stability study: {title}\n\n");
    let _ = writeln!(
        s,
        "Reference: {}. Base scan: {} sets, {} samples. Scored at {} incident directions on a \
         {g}x{g} Shirley-Chiu grid per hemisphere. {} seeds per level; trials other than the \
         noise sweep carry {}% baseline noise. {} trials in {:.1} s.\n",
        study.reference,
        study.base_sets,
        study.base_samples,
        study.score_directions.len(),
        o.seeds,
        sig(100.0 * o.baseline_noise),
        study.trials.len(),
        study.seconds,
        g = o.grid,
    );
    s.push_str(
        "Each cell is the median over seeds with the IQR in brackets; **bold** cells break the \
         rule (IQR > median/2, and IQR above a floor: 0.005 for errors, 0.001 for parameters). A level is unstable if any error or parameter \
         breaks it, if a Walter fit reports non-convergence, or if a fit fails. Errors: \
         `rel_rms`, `log_rms` (decades) and `hemi_err` (mean absolute error of hemispherical \
         R and T) from `fit::metrics`. The Ward route is scored through its interpolated \
         model's own evaluation (no tensor tree in between). Walter parameters are the front \
         side's; a lobe with no weight (ksr or kst 0) has no identifiable shape and is shown \
         as `-`.\n\n",
    );
    for &m in &o.methods {
        let names: Vec<&str> = stability::quantities(m).iter().map(|q| q.0).collect();
        let _ = writeln!(s, "## {m}\n");
        let _ = writeln!(
            s,
            "| perturbation | level | {} | non-conv. | failed | unstable because |",
            names.join(" | ")
        );
        let _ = writeln!(s, "|{}", "---|".repeat(names.len() + 5));
        for r in study.rows.iter().filter(|r| r.method == m) {
            let cells: Vec<String> = names.iter().map(|n| cell(r, n)).collect();
            let _ = writeln!(
                s,
                "| {} | {} | {} | {}/{} | {} | {} |",
                r.kind,
                r.label,
                cells.join(" | "),
                r.nonconverged,
                r.trials,
                r.failures,
                if r.flags.is_empty() {
                    String::new()
                } else {
                    r.flags.join(", ")
                }
            );
        }
        s.push('\n');
        for (kind, _) in &o.levels {
            let _ = writeln!(
                s,
                "![{m} under {kind}: errors vs level]({}) ![{m} under {kind}: parameters vs level]({})\n",
                chart_name(m, *kind),
                parameter_chart_name(m, *kind)
            );
        }
    }
    s
}
