//! `goniod plan check FILE [--json]`: validate and cost a scan plan without moving anything.

use anyhow::{Context, Result};
use goniod::acquisition::check::check;
use goniod::acquisition::kinematics::InstrumentModel;
use goniod::acquisition::plan::{PlanFormat, ScanPlan};
use std::path::PathBuf;

/// Arguments of `goniod plan`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub command: PlanCommand,
}

#[derive(clap::Subcommand, Debug)]
pub enum PlanCommand {
    /// Validate a plan (TOML or JSON) and report points, duration, bytes and violations.
    /// Exits with status 1 when the plan has violations.
    Check(CheckArgs),
}

#[derive(clap::Args, Debug)]
pub struct CheckArgs {
    /// The plan file (`.toml` or `.json`; otherwise detected from the content).
    pub file: PathBuf,
    /// Print the report as JSON: `{points, duration_s, bytes, violations: [{field, message}]}`.
    #[arg(long)]
    pub json: bool,
    /// Instrument model (JSON, as `goniod scan model` prints it) to check against instead of
    /// the nominal pgII figures.
    #[arg(long)]
    pub instrument: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    match args.command {
        PlanCommand::Check(a) => run_check(a),
    }
}

fn run_check(a: CheckArgs) -> Result<()> {
    let text = std::fs::read_to_string(&a.file)
        .with_context(|| format!("cannot read plan {}", a.file.display()))?;
    let name = a.file.display().to_string();
    let plan = ScanPlan::parse(&text, PlanFormat::detect(&name, &text), &name)?;
    let instrument = match &a.instrument {
        Some(p) => {
            let t = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read instrument model {}", p.display()))?;
            serde_json::from_str::<InstrumentModel>(&t)
                .with_context(|| format!("{}: not an instrument model", p.display()))?
        }
        None => InstrumentModel::nominal(),
    };
    let report = check(&plan, &instrument);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("points      {}", report.points);
        println!("duration_s  {:.1}", report.duration_s);
        println!("bytes       {}", report.bytes);
        if report.violations.is_empty() {
            println!("violations  none");
        } else {
            println!("violations  {}", report.violations.len());
            for v in &report.violations {
                println!("  {}: {}", v.field, v.message);
            }
        }
    }
    if !report.violations.is_empty() {
        std::process::exit(1);
    }
    Ok(())
}
