//! `goniod compare (--scan ID [--database PATH] | FILES...) [--truth MATERIAL] --out DIR`:
//! every candidate representation of one data set (see `goniod::fit::compare`), with its
//! compute time, peak memory, storage and error, as tables, charts and model files.
//!
//! DIR receives `candidates.csv`, `candidates.md`, `candidates.json` (machine-readable, read
//! by `goniod choose --from` and `goniod suggest --from`), the charts `error_vs_time.svg`,
//! `error_vs_storage.svg`, `per_incident.svg`, `hemisphere_map.svg`, and every model under
//! `models/`.

use anyhow::{bail, Context, Result};
use goniod::bsdf::measured::IncidentSet;
use goniod::bsdf::Angles;
use goniod::fit::compare::candidates::CandidateSpec;
use goniod::fit::compare::{self, map, CompareOptions, Comparison, Input};
use goniod::fit::walter::NoiseWeighting;
use goniod::store::{Store, DEFAULT_DB};
use std::path::{Path, PathBuf};

/// Where the measured data comes from, and how to compare (shared by compare, choose and
/// suggest).
#[derive(clap::Args, Debug, Clone)]
pub struct InputArgs {
    /// pab-opto files, one per incident direction and hemisphere.
    pub files: Vec<PathBuf>,
    /// A stored scan instead of files.
    #[arg(long, conflicts_with = "files")]
    pub scan: Option<i64>,
    /// SQLite database holding the scan.
    #[arg(long, default_value = DEFAULT_DB)]
    pub database: PathBuf,
    /// The true material, when known (preset name, material file or model file): errors are
    /// then measured against it; held-out errors are always computed too.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Candidates: `all` (default), `quick`, or labels such as `walter-params,ward-tt3-g5`.
    #[arg(long, default_value = "all")]
    pub candidates: String,
    /// Small and fast: the quick candidate list, 2 Walter restarts, 2x2 Klems strata.
    #[arg(long)]
    pub quick: bool,
    /// Seed of the held-out sample split and the Walter fit.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Shirley-Chiu grid per hemisphere for truth errors.
    #[arg(long, default_value_t = 16)]
    pub grid: usize,
    /// Apply pabopto2bsdf's -t flip to every file.
    #[arg(long)]
    pub flip: bool,
    /// Held-out figures leave out samples with an outgoing theta above this, degrees.
    #[arg(long, default_value_t = goniod::fit::compare::heldout::MAX_THETA_OUT_DEG)]
    pub max_theta_out: f64,
    #[command(flatten)]
    pub calibration: super::calibration_args::CalibrationArgs,
}

/// Arguments of `goniod compare`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    pub input: InputArgs,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Incident direction of the hemisphere map, `THETA,PHI` (default: the measured direction
    /// nearest the median theta).
    #[arg(long)]
    pub map_incident: Option<String>,
}

/// The data and its stored size.
pub struct Loaded {
    pub sets: Vec<IncidentSet>,
    pub material: Option<String>,
    pub stored_blob_bytes: Option<u64>,
    /// `1/sr` or `relative units`.
    pub units: String,
    /// The Walter fits' noise weighting (on for raw exports unless `--noise-weights off`).
    pub noise: NoiseWeighting,
}

/// Reads the files or the scan.
pub fn load(input: &InputArgs) -> Result<Loaded> {
    match (input.scan, input.files.is_empty()) {
        (Some(id), _) => {
            let rt = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
            rt.block_on(async {
                let store = Store::open(&input.database)
                    .await
                    .with_context(|| format!("cannot open {}", input.database.display()))?;
                let rec = store.scan(id).await?;
                let units = store.units_of(&[id]).await?;
                let sets = goniod::jobs::data::load_sets(&store, &[id])
                    .await
                    .map_err(|e| anyhow::anyhow!("scan {id}: {e}"))?;
                let blob = store
                    .stored_blob_bytes(id)
                    .await
                    .context("measuring the scan's stored size")?;
                store.close().await;
                Ok(Loaded {
                    sets,
                    material: Some(rec.material),
                    stored_blob_bytes: Some(blob),
                    units,
                    noise: NoiseWeighting::Off,
                })
            })
        }
        (None, false) => {
            let read = input.calibration.resolve(input.flip)?.read(&input.files)?;
            let material = read.sets.iter().find_map(|s| s.label.clone());
            Ok(Loaded {
                sets: read.sets,
                material,
                stored_blob_bytes: None,
                units: read.units.to_string(),
                noise: read.noise,
            })
        }
        (None, true) => bail!("give pab-opto FILES or --scan ID"),
    }
}

/// The comparison options the flags describe.
pub fn options(input: &InputArgs) -> Result<CompareOptions> {
    let mut o = CompareOptions {
        seed: input.seed,
        grid: input.grid,
        ..CompareOptions::default()
    };
    if input.grid == 0 || input.grid > 128 {
        bail!("--grid must be 1..=128, got {}", input.grid);
    }
    o.walter.seed = input.seed;
    o.max_theta_out = input.max_theta_out;
    o.candidates = if input.quick && input.candidates == "all" {
        CandidateSpec::quick()
    } else {
        CandidateSpec::parse_list(&input.candidates)
            .map_err(|e| anyhow::anyhow!("--candidates: {e}"))?
    };
    if input.quick {
        o.walter.restarts = 2;
        o.klems_strata = 2;
    }
    Ok(o)
}

fn parse_angles(s: &str, flag: &str) -> Result<Angles> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [t, p] = parts.as_slice() else {
        bail!("{flag} must be THETA,PHI in degrees, got `{s}`");
    };
    let theta: f64 = t.parse().with_context(|| format!("{flag}: theta `{t}`"))?;
    let phi: f64 = p.parse().with_context(|| format!("{flag}: phi `{p}`"))?;
    Ok(Angles::new(theta, phi))
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

/// Runs the comparison and writes DIR; returns it.
pub fn run_into(input: &InputArgs, out: &Path, map_incident: Option<&str>) -> Result<Comparison> {
    let opts = options(input)?;
    let want = map_incident
        .map(|s| parse_angles(s, "--map-incident"))
        .transpose()?;
    let loaded = load(input)?;
    let mut opts = CompareOptions {
        units: loaded.units.clone(),
        ..opts
    };
    opts.walter.noise = loaded.noise;
    let truth = match &input.truth {
        Some(p) => Some((super::load_material(p)?, p.display().to_string())),
        None => None,
    };
    let inp = Input {
        sets: &loaded.sets,
        truth: truth
            .as_ref()
            .map(|(m, n)| (m as &dyn goniod::bsdf::Bsdf, n.clone())),
        material: loaded.material.clone(),
        stored_blob_bytes: loaded.stored_blob_bytes,
    };
    let mut bar = super::progress::Progress::fraction("compare");
    let progress = |f: f64, stage: &str| bar.set_fraction(f, stage);
    let outcome = compare::compare(
        &inp,
        &opts,
        &goniod::memory::AllocMeter,
        &goniod::clock::WallClock::new(),
        &progress,
    )?;
    bar.finish();
    std::fs::create_dir_all(out.join("models"))
        .with_context(|| format!("cannot create {}", out.join("models").display()))?;
    for (name, text) in &outcome.files {
        write(&out.join(name), text)?;
    }
    let hemi = map::best_map(&loaded.sets, &outcome, want, 40);
    for (name, text) in goniod::report::report_files(&outcome.comparison, hemi.as_ref())? {
        write(&out.join(name), &text)?;
    }
    Ok(outcome.comparison)
}

/// Reads DIR/candidates.json.
pub fn load_comparison(dir: &Path) -> Result<Comparison> {
    let p = dir.join("candidates.json");
    let text = std::fs::read_to_string(&p).with_context(|| {
        format!(
            "cannot read {} (run goniod compare --out {} first)",
            p.display(),
            dir.display()
        )
    })?;
    serde_json::from_str(&text).with_context(|| format!("{}: not a goniod comparison", p.display()))
}

pub fn run(a: Args) -> Result<()> {
    let t = std::time::Instant::now();
    let c = run_into(&a.input, &a.out, a.map_incident.as_deref())?;
    print!("{}", goniod::report::tables::markdown(&c));
    println!(
        "\nwrote {} ({} candidates, {:.1} s)",
        a.out.display(),
        c.candidates.len(),
        t.elapsed().as_secs_f64()
    );
    Ok(())
}
