//! `goniod score TRUTH MODEL --incident "t,p;t,p;..."`: truth metrics of MODEL against TRUTH
//! (`goniod::fit::metrics`), printed as JSON with exactly the keys `rel_rms`, `log_rms`,
//! `hemi_abs_err_mean`, `hemi_abs_err_max`.
//!
//! TRUTH and MODEL are any model goniod loads (LBNL XML, Walter JSON or PARAMS.json). TRUTH may
//! also be a simulator preset name (`frosted-glass`, ...) or a material file (JSON/TOML, e.g.
//! `config/materials/*.toml`): the core's `formats::material` evaluates exactly what the
//! simulator measures.

use anyhow::{bail, Context, Result};
use goniod::bsdf::{Angles, Bsdf, Dir};
use goniod::fit::metrics::{score_report, DEFAULT_GRID};
use std::path::{Path, PathBuf};

/// Arguments of `goniod score`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The reference: a model file, or a simulator material TOML of type "walter".
    pub truth: PathBuf,
    /// The model to score.
    pub model: PathBuf,
    /// Incident directions as "theta,phi;theta,phi;..." in degrees (theta > 90: back side).
    #[arg(long, default_value = "0,0;20,0;40,0;60,0")]
    pub incident: String,
    /// Shirley-Chiu grid size per hemisphere.
    #[arg(long, default_value_t = DEFAULT_GRID)]
    pub grid: usize,
    /// Also print each incident direction's numbers (to stderr).
    #[arg(long)]
    pub per_incident: bool,
}

/// Parses "t,p;t,p;..." naming the bad item.
pub fn parse_incident(s: &str) -> Result<Vec<Dir>> {
    let mut v = Vec::new();
    for (k, item) in s.split(';').enumerate() {
        let item = item.trim();
        if item.is_empty() {
            continue;
        }
        let parts: Vec<&str> = item.split(',').map(str::trim).collect();
        if parts.len() != 2 {
            bail!("--incident item {} `{item}`: expected `theta,phi`", k + 1);
        }
        let num = |t: &str, what: &str| -> Result<f64> {
            let x: f64 = t.parse().with_context(|| {
                format!(
                    "--incident item {} `{item}`: {what} `{t}` is not a number",
                    k + 1
                )
            })?;
            if !x.is_finite() {
                bail!("--incident item {} `{item}`: {what} is not finite", k + 1);
            }
            Ok(x)
        };
        let theta = num(parts[0], "theta")?;
        let phi = num(parts[1], "phi")?;
        if !(0.0..=180.0).contains(&theta) || theta == 90.0 {
            bail!(
                "--incident item {} `{item}`: theta must be in [0, 180] and not 90",
                k + 1
            );
        }
        v.push(Angles::new(theta, phi).dir());
    }
    if v.is_empty() {
        bail!("--incident: no directions given");
    }
    Ok(v)
}

/// Loads TRUTH: a simulator preset name, a material file (JSON/TOML, as the simulator reads
/// them), or any model file.
fn load_truth(path: &Path) -> Result<Box<dyn Bsdf>> {
    Ok(Box::new(super::load_material(path)?))
}

pub fn run(args: Args) -> Result<()> {
    let incident = parse_incident(&args.incident)?;
    let truth = load_truth(&args.truth)?;
    let model = super::load_model(&args.model)?;
    let r = score_report(truth.as_ref(), &model, &incident, args.grid).with_context(|| {
        format!(
            "scoring {} against {}",
            args.model.display(),
            args.truth.display()
        )
    })?;
    if args.per_incident {
        for p in &r.per_incident {
            eprintln!(
                "theta {:.2} phi {:.2}: rel_rms {:.6} log_rms {:.6} hemi_abs_err R {:.3e} T {:.3e}",
                p.theta, p.phi, p.rel_rms, p.log_rms, p.hemi_abs_err[0], p.hemi_abs_err[1]
            );
        }
    }
    print!("{}", super::report_json(&r.scores)?);
    Ok(())
}
