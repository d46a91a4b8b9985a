//! `goniod plan check FILE [--json] [--config FILE]`: validate and cost a scan plan without
//! moving anything.
//!
//! The estimate is the daemon's: the same duration model, the instrument model `goniod serve`
//! would plan with under the same configuration (gonio-sim's own for the default simulated
//! device), and the configured clock factor (`[device] speed`).

use anyhow::{Context, Result};
use goniod::acquisition::check::check;
use goniod::acquisition::duration::{self, DurationModel};
use goniod::acquisition::kinematics::InstrumentModel;
use goniod::acquisition::plan::{PlanFormat, ScanPlan};
use goniod::config::Config;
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
    /// Print the report as JSON: `{points, duration_s, device_s, clock_factor, instrument,
    /// bytes, violations: [{field, message}], warnings: [{field, message}]}`.
    #[arg(long)]
    pub json: bool,
    /// The daemon's configuration (as for `goniod serve`; GONIOD_* variables apply too): its
    /// `[device]` decides the instrument model and the clock factor.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Instrument model (JSON, as `goniod scan model` prints it) to check against instead of
    /// the configured device's.
    #[arg(long)]
    pub instrument: Option<PathBuf>,
}

/// `125.4` -> `"2 min 5 s"`, `3725` -> `"1 h 2 min"`.
fn minutes_text(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    match (s / 3600, (s % 3600) / 60, s % 60) {
        (0, 0, sec) => format!("{sec} s"),
        (0, m, sec) => format!("{m} min {sec} s"),
        (h, m, _) => format!("{h} h {m} min"),
    }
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
    let config = Config::load(a.config.as_deref())?;
    let (instrument, label) = match &a.instrument {
        Some(p) => {
            let t = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read instrument model {}", p.display()))?;
            let m = serde_json::from_str::<InstrumentModel>(&t)
                .with_context(|| format!("{}: not an instrument model", p.display()))?;
            (m, format!("{} (--instrument)", p.display()))
        }
        None => duration::offline_instrument(&config.device),
    };
    let model = DurationModel::new(&instrument, duration::clock_factor(&config.device));
    let report = check(&plan, model, &label);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("points      {}", report.points);
        println!(
            "duration_s  {:.1} ({})",
            report.duration_s,
            minutes_text(report.duration_s)
        );
        println!("device_s    {:.1}", report.device_s);
        println!(
            "bytes       {} ({})",
            report.bytes,
            goniod::report::numbers::si_bytes(report.bytes)
        );
        println!("instrument  {}", report.instrument);
        println!(
            "clock       {} device s per wall s{}",
            report.clock_factor,
            match config.device.kind {
                goniod::config::DeviceKind::Simulated => " ([device] speed)",
                _ => "",
            }
        );
        for w in &report.warnings {
            println!("warning     {}: {}", w.field, w.message);
        }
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

#[cfg(test)]
mod tests {
    #[test]
    fn durations_read_in_minutes() {
        assert_eq!(super::minutes_text(42.4), "42 s");
        assert_eq!(super::minutes_text(125.4), "2 min 5 s");
        assert_eq!(super::minutes_text(3725.0), "1 h 2 min");
    }
}
