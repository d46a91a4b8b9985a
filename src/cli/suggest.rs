//! `goniod suggest (--from DIR | FILES... | --scan ID) --scene SCENE.toml [--count N]`: the
//! next incident directions to measure, chosen where the held-out (leave-one-direction-out)
//! error, grown with the distance to the nearest measured direction, is largest over the
//! scene's incident range (`goniod::fit::compare::suggest`).

use super::choose::{comparison, load_scene};
use super::compare::InputArgs;
use anyhow::{bail, Result};
use goniod::bsdf::{Angles, Dir};
use goniod::fit::compare::suggest::suggest;
use std::path::PathBuf;

// `--from` and the flattened compare inputs are declared again in `goniod choose`: clap
// declarations, each with its own help text, which a shared struct would have to give up.
/// Arguments of `goniod suggest`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A directory written by `goniod compare`.
    #[arg(long)]
    pub from: Option<PathBuf>,
    /// Or the inputs of `goniod compare` (the comparison then runs first, into `--work`).
    #[command(flatten)]
    pub input: InputArgs,
    /// Where a fresh comparison is written when `--from` is not given.
    #[arg(long, default_value = "suggest.compare")]
    pub work: PathBuf,
    /// The scene (its incident directions or range are where error matters).
    #[arg(long)]
    pub scene: PathBuf,
    /// How many directions to propose.
    #[arg(long, default_value_t = 3)]
    pub count: usize,
    /// Whose held-out errors to use (default: the candidate with the lowest held-out error).
    #[arg(long)]
    pub candidate: Option<String>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: Args) -> Result<()> {
    if a.count == 0 || a.count > 100 {
        bail!("--count must be 1..=100, got {}", a.count);
    }
    let scene = load_scene(&a.scene)?;
    let (c, _) = comparison(a.from.as_deref(), &a.input, &a.work)?;
    let r = match &a.candidate {
        Some(l) => c
            .candidates
            .iter()
            .find(|r| &r.label == l)
            .ok_or_else(|| anyhow::anyhow!("--candidate {l}: not in the comparison"))?,
        None => c
            .candidates
            .iter()
            .filter(|r| r.heldout_error.is_some())
            .min_by(|x, y| {
                let e = |r: &goniod::fit::compare::Candidate| {
                    r.heldout_error.map(|e| e.rel_rms).unwrap_or(f64::INFINITY)
                };
                e(x).total_cmp(&e(y))
            })
            .ok_or_else(|| anyhow::anyhow!("the comparison has no held-out errors"))?,
    };
    let measured: Vec<Dir> = c.measured.incident.iter().map(|a| a.dir()).collect();
    let grid: Vec<Dir> = scene.incident_dirs().unwrap_or_else(|| {
        // No scene directions: every 5 degrees of theta over the measured range, at the
        // measured azimuths.
        let max_t = c
            .measured
            .incident
            .iter()
            .map(|a| a.theta.min(89.0))
            .fold(0.0, f64::max);
        let mut phis: Vec<f64> = c.measured.incident.iter().map(|a| a.phi).collect();
        phis.sort_by(f64::total_cmp);
        phis.dedup_by(|x, y| (*x - *y).abs() < 1e-6);
        let mut v = Vec::new();
        let mut t = 0.0;
        while t <= max_t + 1e-9 {
            for &p in &phis {
                v.push(Angles::new(t, p).dir());
            }
            t += 5.0;
        }
        v
    });
    let s = suggest(&r.per_incident, &measured, &grid, a.count);
    if a.json {
        print!("{}", super::report_json(&s)?);
        return Ok(());
    }
    println!(
        "next incident directions to measure (from {}'s held-out errors, {} measured, {} scene directions):",
        r.label,
        measured.len(),
        grid.len()
    );
    for (k, x) in s.iter().enumerate() {
        println!(
            "{}. theta {:.1} phi {:.1}: {}",
            k + 1,
            x.incident.theta,
            x.incident.phi,
            x.reason
        );
    }
    if s.is_empty() {
        println!("(none: every scene direction is within 1 degree of a measured one)");
    }
    Ok(())
}
