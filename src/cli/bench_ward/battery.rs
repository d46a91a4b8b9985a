//! `goniod bench ward battery`: every battery material through goniod and RADIANCE in one
//! command, both timed end to end (files in, XML out) and both scored against the truth.
//!
//! Per case: the case's pab-opto files are generated; `goniod fit ward` runs as its own
//! process (this executable), as a user runs it, and RADIANCE runs `pabopto2bsdf -n 2` then
//! `bsdf2ttree -g N`; a run under 2 s is repeated three times, for both tools alike, and the
//! fastest counts. Both trees are scored at the measured incidences and at unmeasured ones
//! between them on the 32 and 256 grids, next to the floor: the truth's own tree at the same
//! rank and resolution. The table is printed as Markdown (for `docs/benchmarks.md`) and
//! written as JSON beside the files.

use super::{case, generate, Case};
use anyhow::{bail, Context, Result};
use goniod::bsdf::ttree::TreeOptions;
use goniod::bsdf::{Bsdf, Dir};
use goniod::fit::{export, metrics};
use goniod::formats::xml::{self, Metadata};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

/// The battery, smallest first. `redirecting-film` (25 incidences, rank 4) is left out of
/// the default list: RADIANCE needs about half an hour for it on two cores.
pub const CASES: &[&str] = &[
    "lambertian",
    "matte",
    "translucent-r",
    "translucent-t",
    "glossy-dielectric-r",
    "glossy-dielectric-t",
    "glossy-metal",
    "frosted-glass",
    "grazing",
];

/// Arguments of `goniod bench ward battery`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Working folder: one subfolder per case with its files, both XMLs and the scores.
    #[arg(long)]
    pub dir: PathBuf,
    /// Cases to run (comma-separated); default: the battery without `redirecting-film`.
    #[arg(long, value_delimiter = ',')]
    pub cases: Vec<String>,
    /// Tree resolution (`-g`) of both tools.
    #[arg(long, default_value_t = 6)]
    pub resolution: u32,
    /// pyradiance virtual environment (default `$GONIO_RADIANCE_VENV`, else `target/venv`).
    #[arg(long)]
    pub radiance: Option<PathBuf>,
    /// Run goniod only (RADIANCE's columns are left empty).
    #[arg(long)]
    pub no_radiance: bool,
}

/// One tool's figures on one case.
#[derive(Debug, Default, Serialize)]
struct ToolRow {
    seconds: f64,
    xml_bytes: usize,
    measured_32: Option<metrics::Scores>,
    unmeasured_32: Option<metrics::Scores>,
    measured_256: Option<metrics::Scores>,
    unmeasured_256: Option<metrics::Scores>,
}

#[derive(Debug, Serialize)]
struct CaseRow {
    case: String,
    files: usize,
    samples: usize,
    rank: u32,
    goniod: ToolRow,
    radiance: Option<ToolRow>,
    /// The truth's own tree at the same rank and resolution.
    floor: ToolRow,
    /// goniod's per-stage errors (`fit ward --summary`).
    stages: serde_json::Value,
}

/// RADIANCE's binaries and library folder inside a pyradiance virtual environment.
struct Radiance {
    bin: PathBuf,
    lib: PathBuf,
}

fn find_radiance(venv: &Path) -> Result<Radiance> {
    let lib = venv.join("lib");
    let entries = std::fs::read_dir(&lib)
        .with_context(|| format!("no pyradiance venv at {}", venv.display()))?;
    for e in entries.flatten() {
        let pkg = e.path().join("site-packages").join("pyradiance");
        if pkg.join("bin").join("pabopto2bsdf").exists() {
            return Ok(Radiance {
                bin: pkg.join("bin"),
                lib: pkg.join("lib"),
            });
        }
    }
    bail!(
        "pyradiance with pabopto2bsdf not found under {} (run .ci/run, or pass --no-radiance)",
        venv.display()
    )
}

pub fn run(args: Args) -> Result<()> {
    let names: Vec<String> = if args.cases.is_empty() {
        CASES.iter().map(|s| s.to_string()).collect()
    } else {
        args.cases.clone()
    };
    let radiance = if args.no_radiance {
        None
    } else {
        let venv = args
            .radiance
            .clone()
            .or_else(|| std::env::var_os("GONIO_RADIANCE_VENV").map(PathBuf::from))
            .unwrap_or_else(|| PathBuf::from("target/venv"));
        Some(find_radiance(&venv)?)
    };
    let exe = std::env::current_exe().context("cannot find the goniod executable")?;
    let mut rows = Vec::new();
    let n_cases = names.len() as u64;
    let mut bar = crate::cli::progress::Progress::count("bench ward battery", n_cases, "cases");
    for (k, name) in names.iter().enumerate() {
        bar.set_count(k as u64, n_cases, name);
        let c = case(name, None)?;
        let d = args.dir.join(name);
        let files_dir = d.join("files");
        if files_dir.exists() {
            std::fs::remove_dir_all(&files_dir)
                .with_context(|| format!("cannot clear {}", files_dir.display()))?;
        }
        let (files, samples) = generate(&c, name, &files_dir)?;
        let rank = if name == "redirecting-film" || name == "aniso" {
            4
        } else {
            3
        };
        bar.note(&format!("{name}: {} files, {samples} samples", files.len()));

        let (goniod, stages) = goniod_case(&exe, &c, name, &files, &d, rank, args.resolution)?;
        let radiance_row = match &radiance {
            None => None,
            Some(r) => Some(radiance_case(r, &c, &files, &d, args.resolution)?),
        };
        let floor = floor_row(&c, rank, args.resolution)?;
        let row = CaseRow {
            case: name.clone(),
            files: files.len(),
            samples,
            rank,
            goniod,
            radiance: radiance_row,
            floor,
            stages,
        };
        bar.note(&table_line(&row));
        rows.push(row);
        bar.set_count(k as u64 + 1, n_cases, "");
    }
    bar.finish();
    std::fs::create_dir_all(&args.dir)
        .with_context(|| format!("cannot create {}", args.dir.display()))?;
    let json = args.dir.join("battery.json");
    std::fs::write(&json, serde_json::to_string_pretty(&rows)? + "\n")
        .with_context(|| format!("cannot write {}", json.display()))?;
    println!("{}", table(&rows));
    println!("(JSON with per-stage errors: {})", json.display());
    Ok(())
}

/// goniod's side of a case: `goniod fit ward` timed as a user runs it (the fastest of three
/// when short, see [`best_of`]), then once more with
/// the summary (whose stage errors, leave-one-out interpolation and the tree against the
/// model, cost extra work); the tree's scores and the summary's stage errors.
fn goniod_case(
    exe: &Path,
    c: &Case,
    name: &str,
    files: &[PathBuf],
    d: &Path,
    rank: u32,
    resolution: u32,
) -> Result<(ToolRow, serde_json::Value)> {
    let goniod_xml = d.join("goniod.xml");
    let summary = d.join("goniod_summary.json");
    let fit = |extra: &[&std::ffi::OsStr]| -> Result<f64> {
        let t = Instant::now();
        let status = Command::new(exe)
            .args(["fit", "ward"])
            .args(files)
            .arg("--out")
            .arg(&goniod_xml)
            .args(["--rank", &rank.to_string(), "--resolution"])
            .arg(resolution.to_string())
            .args(extra)
            .stdout(Stdio::null())
            .status()
            .context("cannot run goniod fit ward")?;
        if !status.success() {
            bail!("{name}: goniod fit ward failed ({status})");
        }
        Ok(t.elapsed().as_secs_f64())
    };
    let goniod_s = best_of(|| fit(&[]))?;
    fit(&["--summary".as_ref(), summary.as_os_str()])?;
    let mut goniod = score_file(c, &goniod_xml)?;
    goniod.seconds = goniod_s;
    let stages = std::fs::read_to_string(&summary)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v.get("stages").cloned())
        .unwrap_or(serde_json::Value::Null);
    Ok((goniod, stages))
}

/// Runs shorter than this are repeated (both tools alike) and the fastest is reported: a
/// 0.1 s process on two shared cores varies by tens of percent from one run to the next.
const SHORT_RUN_S: f64 = 2.0;
/// Runs of a short case, the first included.
const SHORT_RUNS: usize = 3;

/// The fastest of `run`'s times: once, or [`SHORT_RUNS`] times when the first is under
/// [`SHORT_RUN_S`] (the same rule for goniod and RADIANCE).
fn best_of(mut run: impl FnMut() -> Result<f64>) -> Result<f64> {
    let first = run()?;
    let mut best = first;
    if first < SHORT_RUN_S {
        for _ in 1..SHORT_RUNS {
            best = best.min(run()?);
        }
    }
    Ok(best)
}

/// RADIANCE's side of a case: `pabopto2bsdf -n 2` then `bsdf2ttree -g N`, timed together
/// (the fastest of three when short, as goniod's), and the tree's scores.
fn radiance_case(
    r: &Radiance,
    c: &Case,
    files: &[PathBuf],
    d: &Path,
    resolution: u32,
) -> Result<ToolRow> {
    let sir = d.join("radiance.sir");
    let rad_xml = d.join("radiance.xml");
    let secs = best_of(|| {
        let t = Instant::now();
        run_to_file(r, "pabopto2bsdf", &["-n".into(), "2".into()], files, &sir)?;
        run_to_file(
            r,
            "bsdf2ttree",
            &["-g".into(), resolution.to_string()],
            std::slice::from_ref(&sir),
            &rad_xml,
        )?;
        Ok(t.elapsed().as_secs_f64())
    })?;
    let mut row = score_file(c, &rad_xml)?;
    row.seconds = secs;
    Ok(row)
}

/// Runs a RADIANCE program with `args` then `inputs`, its standard output into `out`.
fn run_to_file(
    r: &Radiance,
    program: &str,
    args: &[String],
    inputs: &[PathBuf],
    out: &Path,
) -> Result<()> {
    let file =
        std::fs::File::create(out).with_context(|| format!("cannot write {}", out.display()))?;
    let path = match std::env::var_os("PATH") {
        Some(p) => {
            let mut v = vec![r.bin.clone()];
            v.extend(std::env::split_paths(&p));
            std::env::join_paths(v).context("PATH")?
        }
        None => r.bin.clone().into_os_string(),
    };
    let status = Command::new(r.bin.join(program))
        .args(args)
        .args(inputs)
        .env("PATH", path)
        .env("RAYPATH", format!(".:{}", r.lib.display()))
        .stdout(file)
        .status()
        .with_context(|| format!("cannot run {program}"))?;
    if !status.success() {
        bail!("{program} failed ({status})");
    }
    Ok(())
}

fn dirs(c: &Case) -> (Vec<Dir>, Vec<Dir>) {
    (
        c.measured.iter().map(|a| a.dir()).collect(),
        c.unmeasured.iter().map(|a| a.dir()).collect(),
    )
}

fn score_model(c: &Case, model: &dyn Bsdf) -> Result<ToolRow> {
    let (m, u) = dirs(c);
    let truth = c.truth.as_ref();
    Ok(ToolRow {
        measured_32: Some(metrics::score(truth, model, &m, 32)?),
        unmeasured_32: Some(metrics::score(truth, model, &u, 32)?),
        measured_256: Some(metrics::score(truth, model, &m, 256)?),
        unmeasured_256: Some(metrics::score(truth, model, &u, 256)?),
        ..ToolRow::default()
    })
}

fn score_file(c: &Case, path: &Path) -> Result<ToolRow> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let model = xml::read(&text, &path.display().to_string())?;
    let mut row = score_model(c, &model)?;
    row.xml_bytes = text.len();
    Ok(row)
}

/// The truth's own tree, sampled as goniod samples its model (cell means where a cell is
/// steep) at the same rank, resolution and pruning: what a perfect model would score.
fn floor_row(c: &Case, rank: u32, resolution: u32) -> Result<ToolRow> {
    let opts = TreeOptions {
        log2_res: resolution,
        ..TreeOptions::default()
    };
    let truth = c.truth.as_ref();
    let trees = export::trees_with(&[c.component], rank, &opts, |_| {
        |i: Dir, o: Dir| truth.eval(i, o)
    })?;
    let doc = export::trees_xml(&Metadata::default(), trees)?;
    let mut row = score_model(c, &doc)?;
    row.xml_bytes = xml::to_string(&doc).len();
    Ok(row)
}

fn pair(s: &Option<metrics::Scores>) -> (f64, f64) {
    s.map(|s| (s.rel_rms, s.log_rms))
        .unwrap_or((f64::NAN, f64::NAN))
}

fn table_line(r: &CaseRow) -> String {
    let g = &r.goniod;
    let f = |x: f64| {
        if x.is_nan() {
            "-".to_string()
        } else {
            format!("{x:.3}")
        }
    };
    let cell = |t: &ToolRow| {
        let (mr, ml) = pair(&t.measured_32);
        let (ur, ul) = pair(&t.unmeasured_32);
        let (mr2, ml2) = pair(&t.measured_256);
        let (ur2, ul2) = pair(&t.unmeasured_256);
        format!(
            "{} / {} | {} / {} | {} / {} | {} / {}",
            f(mr),
            f(ur),
            f(ml),
            f(ul),
            f(mr2),
            f(ur2),
            f(ml2),
            f(ul2)
        )
    };
    let (rad_s, rad_cells, speedup) = match &r.radiance {
        Some(t) => (
            format!("{:.2}", t.seconds),
            cell(t),
            format!("{:.1}x", t.seconds / g.seconds.max(1e-9)),
        ),
        None => ("-".into(), "- | - | - | -".into(), "-".into()),
    };
    format!(
        "| {} | {} | {:.2} | {} | {} | goniod | {} |\n| | | | | | RADIANCE | {} |\n| | | | | | floor | {} |",
        r.case,
        r.samples,
        g.seconds,
        rad_s,
        speedup,
        cell(g),
        rad_cells,
        cell(&r.floor)
    )
}

fn table(rows: &[CaseRow]) -> String {
    let mut s = String::from(
        "| case | samples | goniod s | RADIANCE s | speed-up | | rel_rms meas / unmeas (32) | log_rms meas / unmeas (32) | rel_rms meas / unmeas (256) | log_rms meas / unmeas (256) |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        s += &table_line(r);
        s.push('\n');
    }
    s
}
