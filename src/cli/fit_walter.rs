//! `goniod fit walter FILES... --out PARAMS.json [--ttree OUT.xml] [--cal OUT.cal]`: fit pab-opto
//! files to the Walter model (see `goniod::fit::walter` for the method).

use anyhow::{bail, Context, Result};
use goniod::bsdf::walter::WalterModel;
use goniod::bsdf::Bsdf;
use goniod::fit::export;
use goniod::fit::walter::{fit_weighted_timed, weights_for, FitOptions, Objective, WalterFit};
use goniod::formats::pabopto::calibration::RELATIVE_UNITS;
use goniod::formats::xml::{self, Metadata};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

// The files and `--out` arguments look like `goniod fit ward`'s, but their help differs
// (what `--out` is, whether order matters): clap declarations, kept apart.
/// Arguments of `goniod fit walter`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// pab-opto files, one per incident direction and hemisphere.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Where to write PARAMS.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the fitted model as a TensorTree3 XML that RADIANCE loads.
    #[arg(long)]
    pub ttree: Option<PathBuf>,
    /// Tensor-tree resolution: 2^N cells per dimension (bsdf2ttree -g).
    #[arg(long, default_value_t = 6)]
    pub ttree_res: u32,
    /// Also write a self-contained RADIANCE .cal file with a `walter` function.
    #[arg(long)]
    pub cal: Option<PathBuf>,
    /// Exclude samples whose incident or outgoing theta (either side) exceeds this, degrees.
    #[arg(long, default_value_t = 85.0)]
    pub exclude_above: f64,
    /// Multi-start count of each search.
    #[arg(long, default_value_t = 4)]
    pub restarts: usize,
    /// Seed of the subsamples; results are deterministic for a given seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Objective: Ngan's L2, or L2 on log or cube-root compressed values.
    #[arg(long, default_value = "l2", value_parser = parse_objective)]
    pub objective: Objective,
    /// Refractive index reported for the incident side (only eta_o/eta_i is identifiable).
    #[arg(long, default_value_t = 1.0)]
    pub eta_i: f64,
    /// Apply pabopto2bsdf's -t flip to every file.
    #[arg(long)]
    pub flip: bool,
    /// Keep samples that deviate from the fit by more than 25% (no outlier rejection).
    #[arg(long)]
    pub keep_outliers: bool,
    #[command(flatten)]
    pub calibration: super::calibration_args::CalibrationArgs,
}

fn parse_objective(s: &str) -> Result<Objective, String> {
    s.parse()
}

pub fn run(args: Args) -> Result<()> {
    let t_read = Instant::now();
    let read = args.calibration.resolve(args.flip)?.read(&args.files)?;
    let (sets, units) = (read.sets, read.units);
    let read_s = t_read.elapsed().as_secs_f64();
    let opts = FitOptions {
        exclude_above: args.exclude_above,
        restarts: args.restarts,
        seed: args.seed,
        objective: args.objective,
        eta_i: args.eta_i,
        reject_outliers: !args.keep_outliers,
        noise: read.noise,
        ..FitOptions::default()
    };
    if opts.restarts == 0 {
        bail!("--restarts must be at least 1");
    }
    let t_weights = Instant::now();
    let weights = weights_for(&sets)?;
    let weights_s = t_weights.elapsed().as_secs_f64();
    println!(
        "read {} samples from {} files in {read_s:.3} s; solid-angle weights in {weights_s:.3} s",
        sets.iter().map(|s| s.samples.len()).sum::<usize>(),
        sets.len()
    );
    let result = fit_weighted_timed(&sets, &weights, &opts, &goniod::clock::WallClock::new())?;
    write_params(&args.out, &result, units)?;
    report(&result, &args.out);
    if units == RELATIVE_UNITS {
        println!("values are in {RELATIVE_UNITS} (raw detector signal, no flux reference)");
    }
    let model = result.model();
    if let Some(cal) = &args.cal {
        write_cal(cal, &model)?;
    }
    if let Some(tt) = &args.ttree {
        write_ttree(tt, &model, args.ttree_res, units)?;
        println!("wrote {}", tt.display());
    }
    Ok(())
}

/// Writes PARAMS.json (pretty, with a trailing newline); `units` is recorded when relative.
pub fn write_params(path: &Path, fit: &WalterFit, units: &str) -> Result<()> {
    let mut params = fit.params_file();
    if units == RELATIVE_UNITS {
        params.units = Some(units.to_string());
    }
    let text = serde_json::to_string_pretty(&params)?;
    std::fs::write(path, text + "\n").with_context(|| format!("cannot write {}", path.display()))
}

fn report(fit: &WalterFit, out: &Path) {
    let r = &fit.fit;
    println!(
        "wrote {}: {} samples, objective {:.6e} ({}), {:.2} s, converged {}",
        out.display(),
        r.samples,
        r.objective,
        r.metric,
        r.seconds,
        r.converged
    );
    for w in &r.warnings {
        let code = serde_json::to_value(w.code)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default();
        println!("warning {code}: {}", w.message);
    }
}

/// Writes the self-contained .cal file and prints the RADIANCE command that rebuilds the tree.
pub fn write_cal(path: &Path, model: &WalterModel) -> Result<()> {
    std::fs::write(path, model.to_cal())
        .with_context(|| format!("cannot write {}", path.display()))?;
    // bsdf2ttree's own words, checked by probing: by default (`+backward`) it writes the
    // blocks for a source on +Z (goniod's front); `+forward` adds those for a source on -Z
    // (goniod's back), and `-backward` drops the +Z ones.
    let dirs = match (model.front.is_some(), model.back.is_some()) {
        (true, true) => " +forward",
        (false, true) => " +forward -backward",
        _ => "",
    };
    println!("wrote {}; rebuild in RADIANCE with:", path.display());
    println!(
        "  bsdf2ttree -t3{dirs} -f {} walter > OUT.xml",
        path.display()
    );
    Ok(())
}

/// Samples the model into a TensorTree3 XML, one tree per component it holds, as
/// `bsdf2ttree -t3 -g log2_res` samples the `--cal` file's function (see
/// `goniod::fit::export::tensor_tree_xml`), so the two trees hold the same values.
pub fn write_ttree(path: &Path, model: &WalterModel, log2_res: u32, units: &str) -> Result<()> {
    if model.components().is_empty() {
        bail!("the fitted model has no component with a nonzero weight; no tree to write");
    }
    let meta = Metadata::default().with_units(units);
    let x = export::tensor_tree_xml(
        model as &dyn Bsdf,
        &export::TreeSpec::radiance(3, log2_res),
        &meta,
    )?;
    let mut f =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    xml::write(&x, &mut f).with_context(|| format!("cannot write {}", path.display()))?;
    f.flush()?;
    Ok(())
}
