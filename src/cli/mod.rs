//! Command-line interface. Each subcommand lives in its own file with its own `Args`.

use anyhow::Result;
use clap::{Parser, Subcommand};

mod bench_api;
mod bench_device;
mod bench_postgres;
mod bench_soak;
mod bench_store;
mod bench_walter;
mod bench_ward;
mod calibration_args;
mod choose;
mod compare;
mod db;
mod export;
mod fit_walter;
mod fit_ward;
mod import;
mod info;
mod plan;
mod progress;
mod query;
mod results;
mod scan;
mod score;
mod serve;
mod stability;
mod status;
mod suggest;
mod worker;

/// goniod: acquisition, storage and BSDF models for the pgII gonio-photometer.
#[derive(Parser, Debug)]
#[command(
    name = "goniod",
    version,
    about,
    after_help = "Example, a two-minute scan on the simulated pgII, then a fit:\n  \
                  goniod plan check config/plans/check.toml\n  \
                  goniod scan run config/plans/check.toml --sim --database quick/goniod.db\n  \
                  goniod export 1 --database quick/goniod.db --dir quick/scan-1\n  \
                  goniod fit walter quick/scan-1/*.txt --out quick/params.json"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    /// No progress bars or progress lines on stderr (results and errors still print).
    #[arg(long, global = true)]
    pub quiet: bool,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Evaluate a model (XML or Walter JSON) at `theta_in phi_in theta_out phi_out` lines from stdin.
    #[command(after_help = "Example: goniod query quick/model.xml <<< '0 0 30 180'")]
    Query(query::Args),
    /// Components, basis, rank, hemispherical values and health report of a model.
    #[command(after_help = "Example: goniod info quick/model.xml")]
    Info(info::Args),
    /// Fit measurements to a model.
    #[command(subcommand)]
    Fit(FitCommand),
    /// Truth metrics of a model against a reference material or model.
    #[command(
        after_help = "Example: goniod score frosted-glass quick/params.json --incident \"0,0;30,0\""
    )]
    Score(score::Args),
    /// Scan plans.
    #[command(after_help = "Example: goniod plan check config/plans/check.toml")]
    Plan(plan::Args),
    /// Make a scan in the database from pab-opto files.
    #[command(after_help = "Example: goniod import scan/*.txt --material frosted-glass")]
    Import(import::Args),
    /// Write a stored scan as pab-opto files.
    #[command(after_help = "Example: goniod export 1 --dir scan-1")]
    Export(export::Args),
    /// Run scans from the command line.
    #[command(after_help = "Example: goniod scan run config/plans/check.toml --sim")]
    Scan(scan::Args),
    /// Benchmarks (figures go to docs/benchmarks.md).
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Run the daemon: device, run engine, job workers and REST API.
    #[command(after_help = "Example: goniod serve --config lab.toml")]
    Serve(serve::Args),
    /// Fit workers only (no device, no API), for hosts that share a PostgreSQL database.
    #[command(
        after_help = "Example: goniod worker --database postgres://goniod@db.lab/goniod --workers 2 --kinds ward,compare"
    )]
    Worker(worker::Args),
    /// Copy a lab's data between databases; content checksums.
    #[command(subcommand)]
    Db(db::DbCommand),
    /// Ask a running daemon for its health, device, scans and jobs.
    #[command(after_help = "Example: goniod status --address http://127.0.0.1:8080")]
    Status(status::Args),
    /// Regenerate docs/results.md: compare and stability study for every simulator preset.
    #[command(after_help = "Example: goniod results --docs docs --quick")]
    Results(results::Args),
    /// Stability study: repeated fits under noise, fewer directions and samples, outliers, blind zone.
    #[command(
        after_help = "Example: goniod stability --material frosted-glass --out stab --quick"
    )]
    Stability(stability::Args),
    /// Every candidate model of one data set: time, memory, storage, error, charts.
    #[command(after_help = "Example: goniod compare scan-1/*.txt --truth frosted-glass --out cmp")]
    Compare(compare::Args),
    /// The smallest candidate model that meets a scene's requirements.
    #[command(after_help = "Example: goniod choose --from cmp --scene scene.toml --out model.xml")]
    Choose(choose::Args),
    /// The next incident directions worth measuring for a scene.
    #[command(after_help = "Example: goniod suggest --from cmp --scene scene.toml --count 3")]
    Suggest(suggest::Args),
    /// Print version and build provenance.
    Version,
}

#[derive(Subcommand, Debug)]
pub enum FitCommand {
    /// Fit the Walter et al. 2007 microfacet model.
    #[command(
        after_help = "Example: goniod fit walter scan-1/*.txt --out params.json --ttree model.xml"
    )]
    Walter(fit_walter::Args),
    /// The data-driven route of Ward et al. (lobes, mesh, transport, tensor tree / Klems).
    #[command(
        after_help = "Example: goniod fit ward scan-1/*.txt --out model.xml --klems klems.xml"
    )]
    Ward(fit_ward::Args),
}

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// The daemon under load: concurrent status readers during a scan and a fit.
    Api(bench_api::Args),
    /// Driver throughput through a pseudo-terminal.
    Device(bench_device::Args),
    /// Sample ingest on SQLite (and PostgreSQL), jobs per minute with 1, 2, 4 workers.
    Store(bench_store::Args),
    /// Walter fit speed and accuracy.
    Walter(bench_walter::Args),
    /// Ward route speed and accuracy.
    Ward(bench_ward::Args),
    /// Data safety under repeated faults: daemon and simulator kills, SIGTERM with event
    /// streams open, second owners.
    Soak(bench_soak::Args),
}

pub fn run(cli: Cli) -> Result<()> {
    progress::set_quiet(cli.quiet);
    match cli.command {
        Command::Query(a) => query::run(a),
        Command::Info(a) => info::run(a),
        Command::Fit(FitCommand::Walter(a)) => fit_walter::run(a),
        Command::Fit(FitCommand::Ward(a)) => fit_ward::run(a),
        Command::Score(a) => score::run(a),
        Command::Plan(a) => plan::run(a),
        Command::Import(a) => import::run(a),
        Command::Export(a) => export::run(a),
        Command::Scan(a) => scan::run(a),
        Command::Bench(BenchCommand::Api(a)) => bench_api::run(a),
        Command::Bench(BenchCommand::Device(a)) => bench_device::run(a),
        Command::Bench(BenchCommand::Store(a)) => bench_store::run(a),
        Command::Bench(BenchCommand::Walter(a)) => bench_walter::run(a),
        Command::Bench(BenchCommand::Ward(a)) => bench_ward::run(a),
        Command::Bench(BenchCommand::Soak(a)) => bench_soak::run(a),
        Command::Serve(a) => serve::run(a),
        Command::Worker(a) => worker::run(a),
        Command::Db(c) => db::run(c),
        Command::Status(a) => status::run(a),
        Command::Results(a) => results::run(a),
        Command::Stability(a) => stability::run(a),
        Command::Compare(a) => compare::run(a),
        Command::Choose(a) => choose::run(a),
        Command::Suggest(a) => suggest::run(a),
        Command::Version => {
            println!("goniod {} ({})", goniod::VERSION, goniod::GIT_HASH);
            Ok(())
        }
    }
}

/// A JSON report for people, pretty-printed with a final newline: angles at 0.001 degree
/// and other figures at nine significant digits, as `candidates.json`
/// (`goniod::report::numbers::tidy_json`).
pub fn report_json<T: serde::Serialize>(value: &T) -> Result<String> {
    let mut v = serde_json::to_value(value)?;
    goniod::report::numbers::tidy_json(&mut v);
    Ok(serde_json::to_string_pretty(&v)? + "\n")
}

/// Reads and parses a model file (XML or Walter JSON), naming the file in any error.
pub fn load_model(path: &std::path::Path) -> Result<goniod::formats::model::Model> {
    use anyhow::Context;
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read model file {}", path.display()))?;
    let name = path.display().to_string();
    Ok(goniod::formats::model::parse_model(&text, &name)?)
}

/// Reads a truth material: a simulator preset name (`frosted-glass`, ...), a material
/// description (TOML, or JSON with a `type` tag, as the simulator reads them) or any model file
/// (LBNL XML, Walter JSON, PARAMS.json). Errors name the file.
pub fn load_material(path: &std::path::Path) -> Result<goniod::formats::material::Material> {
    use anyhow::Context;
    use goniod::formats::material::{preset, preset_text, Material, MaterialError};
    let name = path.display().to_string();
    if preset_text(&name).is_some() {
        return Ok(preset(&name)?);
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let text = std::fs::read_to_string(path).with_context(|| {
        format!(
            "cannot read material file {name} (nor is it a preset name: {})",
            goniod::formats::material::PRESET_NAMES.join(", ")
        )
    })?;
    let is_spec = ext == "toml"
        || (ext == "json"
            && serde_json::from_str::<serde_json::Value>(&text)
                .ok()
                .is_some_and(|v| v.get("type").is_some()));
    if !is_spec {
        let model = goniod::formats::model::parse_model(&text, &name)?;
        return Ok(Material::Loaded(std::sync::Arc::new(model), name));
    }
    let base = path
        .parent()
        .unwrap_or(std::path::Path::new("."))
        .to_path_buf();
    Ok(Material::from_text(
        &text,
        &ext,
        &name,
        &mut |rel: &str| {
            let p = base.join(rel);
            std::fs::read_to_string(&p)
                .map(|t| (t, p.display().to_string()))
                .map_err(|e| MaterialError::Io {
                    path: p.display().to_string(),
                    detail: e.to_string(),
                })
        },
    )?)
}
