//! `goniod fit ward FILES... --out OUT.xml [--klems KLEMS.xml] [--rank 3|4|auto]
//! [--resolution N|auto] [--symmetry I|Q|B|U|A] [--summary S.json]`: the data-driven route
//! (see `goniod::fit::ward`) from pab-opto files to a tensor tree and a Klems matrix.
//!
//! FILES may mix reflection and transmission and both source sides: each file's component
//! comes from its incident angle and first data point (as `pabopto2bsdf` decides it), and the
//! route groups them itself.

use anyhow::{bail, Context, Result};
use goniod::bsdf::ttree::Prune;
use goniod::fit::ward::{self, output, Symmetry, WardOptions};
use goniod::formats::xml::{self, Metadata};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

// The files and `--out` arguments look like `goniod fit walter`'s, but their help differs
// (what `--out` is, whether order matters): clap declarations, kept apart.
/// Arguments of `goniod fit ward`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// pab-opto files, one per incident direction and hemisphere, in any order.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Where to write the tensor-tree XML.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write a Klems Full XML here.
    #[arg(long)]
    pub klems: Option<PathBuf>,
    /// Tree rank: 3 (isotropic), 4 (anisotropic) or auto (3 when every component is isotropic).
    #[arg(long, default_value = "auto")]
    pub rank: String,
    /// log2 cells per side (bsdf2ttree -g), or auto: the smallest resolving the narrowest lobe.
    #[arg(long, default_value = "6")]
    pub resolution: String,
    /// Symmetry as pabopto2bsdf -s: I, Q, B, A, or U (detect from the phi coverage).
    #[arg(long, default_value = "U")]
    pub symmetry: String,
    /// Pruning: `radiance` (rttree_reduce's 90th percentile rule) or `error:REL` (no value
    /// moves by more than REL relative).
    #[arg(long, default_value = "radiance")]
    pub prune: String,
    /// Weight of RADIANCE's image-neighbourhood term in the transport costs (0: off, the
    /// default; RADIANCE uses 0.1).
    #[arg(long, default_value_t = 0.0)]
    pub neighbourhood_cost: f64,
    /// Stratified samples per side of each Klems patch (incident and outgoing).
    #[arg(long, default_value_t = 3)]
    pub klems_strata: usize,
    /// Write a JSON summary (per-stage seconds, lobes, edges, XML bytes, per-incident errors).
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// Report leave-one-out interpolation errors on anisotropic data too (one more mesh and
    /// its transports per measured incidence; with --summary, isotropic data gets them).
    #[arg(long)]
    pub leave_one_out: bool,
    /// Apply pabopto2bsdf's -t flip to every file.
    #[arg(long)]
    pub flip: bool,
    /// Material name written into the XML.
    #[arg(long, default_value = "goniod Ward fit")]
    pub name: String,
    #[command(flatten)]
    pub calibration: super::calibration_args::CalibrationArgs,
}

#[derive(Serialize)]
struct Seconds {
    read: f64,
    lobes: f64,
    mesh: f64,
    transport: f64,
    tree: f64,
    klems: f64,
    total: f64,
}

#[derive(Serialize)]
struct Summary {
    /// `1/sr` or `relative units`.
    units: &'static str,
    seconds: Seconds,
    files: usize,
    samples: usize,
    lobes: usize,
    edges: usize,
    rank: u32,
    resolution: u32,
    resolution_note: String,
    xml_bytes: usize,
    klems_bytes: Option<usize>,
    meshes: Vec<(String, String, String)>,
    per_incident: Vec<ward::IncidentReport>,
    stages: Stages,
}

/// Where the error comes from, stage by stage (the per-incident numbers are also in
/// `per_incident`): what a reader checks first when a model scores badly.
#[derive(Serialize)]
struct Stages {
    /// Per incident direction: the lobe fit against its samples, the background lobes
    /// against their cell means, and the incidence predicted from the others.
    per_incident: Vec<StageRow>,
    /// The tree against the model it was sampled from, at the measured incidences (32 x 32
    /// grid of `goniod score`): the tree's own quantisation and pruning.
    tree_vs_model: Option<goniod::fit::metrics::Scores>,
    /// Why `tree_vs_model` is missing, if it is.
    tree_vs_model_note: Option<String>,
}

#[derive(Serialize)]
struct StageRow {
    component: String,
    theta: f64,
    phi: f64,
    lobe_fit: ward::StageError,
    background_rel_rms: f64,
    diffuse: f64,
    interpolation: Option<ward::StageError>,
}

fn stages(
    report: &ward::FitReport,
    model: &ward::WardModel,
    tree: &dyn goniod::bsdf::Bsdf,
    sets: &[goniod::bsdf::measured::IncidentSet],
) -> Stages {
    let per_incident = report
        .per_incident
        .iter()
        .map(|r| StageRow {
            component: r.component.clone(),
            theta: r.theta,
            phi: r.phi,
            lobe_fit: ward::StageError {
                rel_rms: r.rel_rms,
                log_rms: r.log_rms,
            },
            background_rel_rms: r.background_rel_rms,
            diffuse: r.diffuse,
            interpolation: r.interpolation,
        })
        .collect();
    // Each measured incidence once (a reflection and a transmission file share theirs).
    let mut incident: Vec<goniod::bsdf::Dir> = Vec::new();
    for s in sets {
        if !incident.iter().any(|d| d.angle_to(s.incident) < 1e-9) {
            incident.push(s.incident);
        }
    }
    let (tree_vs_model, tree_vs_model_note) =
        match goniod::fit::metrics::score(model, tree, &incident, 32) {
            Ok(s) => (Some(s), None),
            Err(e) => (None, Some(e.to_string())),
        };
    Stages {
        per_incident,
        tree_vs_model,
        tree_vs_model_note,
    }
}

fn parse_prune(s: &str) -> Result<Prune> {
    output::parse_prune(s).map_err(|e| anyhow::anyhow!("--prune {e}"))
}

pub fn run(args: Args) -> Result<()> {
    let t_all = Instant::now();
    let (opts, prune) = options(&args)?;
    let t0 = Instant::now();
    let (sets, units) = args
        .calibration
        .resolve(args.flip)?
        .read_sets(&args.files)?;
    let read_s = t0.elapsed().as_secs_f64();
    let samples: usize = sets.iter().map(|s| s.samples.len()).sum();
    let (model, report) = ward::fit_timed(&sets, &opts, &goniod::clock::WallClock::new())?;
    let (rank, resolution, note) = tree_size(&args, &model)?;
    println!("{note}");
    let meta = metadata(&args, &report, rank, resolution).with_units(units);
    let t1 = Instant::now();
    let doc = goniod::fit::export::tensor_tree_xml(
        &model,
        &goniod::fit::export::TreeSpec::cells(rank, resolution, prune),
        &meta,
    )?;
    let text = xml::to_string(&doc);
    write(&args.out, &text)?;
    let tree_s = t1.elapsed().as_secs_f64();
    println!(
        "wrote {} ({} bytes, rank {rank}, -g {resolution})",
        args.out.display(),
        text.len()
    );
    let t2 = Instant::now();
    let klems_bytes = match &args.klems {
        Some(path) => {
            let k = output::klems_xml(&model, args.klems_strata, args.klems_strata, &meta)?;
            let t = xml::to_string(&k);
            write(path, &t)?;
            println!("wrote {} ({} bytes, Klems Full)", path.display(), t.len());
            Some(t.len())
        }
        None => None,
    };
    let klems_s = t2.elapsed().as_secs_f64();
    print_report(&args, &report, samples, units);
    if let Some(path) = &args.summary {
        let s = Summary {
            units,
            seconds: Seconds {
                read: read_s,
                lobes: report.seconds_lobes,
                mesh: report.seconds_mesh,
                transport: report.seconds_transport,
                tree: tree_s,
                klems: klems_s,
                total: t_all.elapsed().as_secs_f64(),
            },
            files: args.files.len(),
            samples,
            lobes: report.lobes,
            edges: report.edges,
            rank,
            resolution,
            resolution_note: note,
            xml_bytes: text.len(),
            klems_bytes,
            meshes: report.meshes.clone(),
            per_incident: report.per_incident.clone(),
            stages: stages(&report, &model, &doc, &sets),
        };
        write(path, &(serde_json::to_string_pretty(&s)? + "\n"))?;
    }
    Ok(())
}

/// The fit's options and the tree's pruning from the command line, checked before any file
/// is read.
fn options(args: &Args) -> Result<(WardOptions, Prune)> {
    let symmetry = Symmetry::parse(&args.symmetry).map_err(anyhow::Error::msg)?;
    let prune = parse_prune(&args.prune)?;
    if args.klems_strata == 0 {
        bail!("--klems-strata must be at least 1");
    }
    if !(args.neighbourhood_cost.is_finite() && args.neighbourhood_cost >= 0.0) {
        bail!(
            "--neighbourhood-cost must be a finite number >= 0, got {}",
            args.neighbourhood_cost
        );
    }
    let opts = WardOptions {
        symmetry,
        neighbourhood_cost: args.neighbourhood_cost,
        // The summary reports interpolation errors: cheap on chains, asked for elsewhere.
        leave_one_out: if args.leave_one_out {
            ward::LeaveOneOut::All
        } else if args.summary.is_some() {
            ward::LeaveOneOut::Chains
        } else {
            ward::LeaveOneOut::Off
        },
        ..WardOptions::default()
    };
    Ok((opts, prune))
}

/// The tree's rank and resolution, given or chosen for the model, and a note saying which.
fn tree_size(args: &Args, model: &ward::WardModel) -> Result<(u32, u32, String)> {
    let rank = match output::parse_rank(&args.rank).map_err(|e| anyhow::anyhow!("--rank {e}"))? {
        None => output::auto_rank(model),
        Some(r) => r,
    };
    let (resolution, note) = match output::parse_resolution(&args.resolution, Some(rank))
        .map_err(|e| anyhow::anyhow!("--resolution {e} for rank {rank}"))?
    {
        None => output::auto_resolution(model, rank),
        Some(n) => (n, format!("resolution {n} (given)")),
    };
    Ok((rank, resolution, note))
}

/// The XML's metadata: the material's name and how the model was made.
fn metadata(args: &Args, report: &ward::FitReport, rank: u32, resolution: u32) -> Metadata {
    Metadata {
        name: args.name.clone(),
        manufacturer: "goniod".into(),
        comment: Some(format!(
            "goniod {} Ward route: {} files, {} lobes, {} edges, rank {rank}, -g {resolution}",
            goniod::VERSION,
            args.files.len(),
            report.lobes,
            report.edges
        )),
        ..Metadata::default()
    }
}

/// The meshes and the worst per-incident error, on stdout.
fn print_report(args: &Args, report: &ward::FitReport, samples: usize, units: &str) {
    for (c, sym, mesh) in &report.meshes {
        println!("{c}: {sym}, {mesh}");
    }
    let worst = report
        .per_incident
        .iter()
        .map(|p| p.rel_rms)
        .fold(0.0, f64::max);
    println!(
        "{} files, {samples} samples, {} lobes, {} edges; worst per-incident rel_rms {worst:.4}",
        args.files.len(),
        report.lobes,
        report.edges
    );
    if units == goniod::formats::pabopto::calibration::RELATIVE_UNITS {
        println!("values are in {units} (raw detector signal, no flux reference)");
    }
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}
