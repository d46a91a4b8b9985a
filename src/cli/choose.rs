//! `goniod choose (--from DIR | FILES... | --scan ID) --scene SCENE.toml --out OUT`: the
//! smallest candidate that meets every requirement of the scene, written to OUT, with a table
//! explaining the choice (every candidate, pass/fail per requirement and by how much) printed
//! and written beside OUT as `OUT.choice.md` and `OUT.choice.json`.
//!
//! Errors are evaluated on the scene's incident directions and components: exactly against
//! the true material when the comparison had one (each candidate's file is re-scored), else
//! estimated from held-out errors (`goniod::fit::compare::estimate`). When no candidate meets
//! the scene the command fails, naming the requirement and by how much it was missed.

use super::compare::{self as cmp, InputArgs};
use anyhow::{bail, Context, Result};
use goniod::bsdf::{Component, Dir};
use goniod::fit::compare::choose::{choose, Choice, Evaluated};
use goniod::fit::compare::error::{summarise, truth_errors};
use goniod::fit::compare::scene::Scene;
use goniod::fit::compare::{estimate, Comparison};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

// `--from` and the flattened compare inputs are declared again in `goniod suggest`: clap
// declarations, each with its own help text, which a shared struct would have to give up.
/// Arguments of `goniod choose`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A directory written by `goniod compare`.
    #[arg(long)]
    pub from: Option<PathBuf>,
    /// Or the inputs of `goniod compare` (the comparison then runs first, into `OUT.compare/`).
    #[command(flatten)]
    pub input: InputArgs,
    /// The scene's requirements (TOML; schema in the README).
    #[arg(long)]
    pub scene: PathBuf,
    /// Where to write the chosen model.
    #[arg(long)]
    pub out: PathBuf,
}

/// Reads and checks a scene file.
pub fn load_scene(path: &Path) -> Result<Scene> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read scene file {}", path.display()))?;
    Ok(Scene::parse(&text, &path.display().to_string())?)
}

/// The comparison to choose from: `--from DIR`, or a fresh one into `work`.
pub fn comparison(
    from: Option<&Path>,
    input: &InputArgs,
    work: &Path,
) -> Result<(Comparison, PathBuf)> {
    match from {
        Some(dir) => {
            if !input.files.is_empty() || input.scan.is_some() {
                bail!("give --from DIR or the data (FILES / --scan), not both");
            }
            Ok((cmp::load_comparison(dir)?, dir.to_path_buf()))
        }
        None => Ok((cmp::run_into(input, work, None)?, work.to_path_buf())),
    }
}

/// The scene's directions and components, defaulting to the measured ones.
pub fn scene_grid(scene: &Scene, c: &Comparison) -> (Vec<Dir>, Vec<Component>) {
    let dirs = scene
        .incident_dirs()
        .unwrap_or_else(|| c.measured.incident.iter().map(|a| a.dir()).collect());
    let comps = scene.components().unwrap_or_else(|| {
        c.measured
            .components
            .iter()
            .filter_map(|n| Component::from_name(n))
            .collect()
    });
    (dirs, comps)
}

/// Every candidate's error over the scene, with where it came from.
pub fn evaluate(
    c: &Comparison,
    dir: &Path,
    scene: &Scene,
    truth: Option<&Path>,
    grid: usize,
) -> Result<(Vec<Evaluated>, String)> {
    let (dirs, comps) = scene_grid(scene, c);
    let truth_path = truth
        .map(Path::to_path_buf)
        .or_else(|| c.truth.as_ref().map(PathBuf::from));
    let mut out = Vec::new();
    let source = match truth_path {
        Some(tp) => {
            let truth = super::load_material(&tp)?;
            for r in &c.candidates {
                let model = super::load_model(&dir.join(&r.file))?;
                let e = truth_errors(&truth, model.as_bsdf(), &dirs, &comps, grid);
                out.push(Evaluated {
                    label: r.label.clone(),
                    bytes: r.bytes,
                    error: summarise(&e),
                });
            }
            format!("against the true material {}", tp.display())
        }
        None => {
            for r in &c.candidates {
                if let Some(error) = estimate::over(&r.per_incident, &dirs, &comps) {
                    out.push(Evaluated {
                        label: r.label.clone(),
                        bytes: r.bytes,
                        error,
                    });
                }
            }
            "estimated from held-out measurements".to_string()
        }
    };
    Ok((out, source))
}

/// The explanation table as Markdown.
pub fn table(choice: &Choice, source: &str, n_dirs: usize, comps: &[Component]) -> String {
    let mut s = format!(
        "# Model choice{}\n\nErrors {source}, over {n_dirs} incident directions and {}.\n\n",
        choice
            .scene
            .as_ref()
            .map(|n| format!(" for {n}"))
            .unwrap_or_default(),
        comps
            .iter()
            .map(|c| c.name())
            .collect::<Vec<_>>()
            .join(", ")
    );
    let keys: Vec<String> = choice
        .rows
        .first()
        .map(|r| r.checks.iter().map(|c| c.key.clone()).collect())
        .unwrap_or_default();
    let _ = write!(s, "| candidate | bytes | rel_rms | log_rms | hemi_err |");
    for k in &keys {
        let _ = write!(s, " {k} |");
    }
    s.push_str(" verdict |\n|");
    s.push_str(&"---|".repeat(6 + keys.len()));
    s.push('\n');
    for r in &choice.rows {
        let _ = write!(
            s,
            "| {} | {} | {:.4} | {:.4} | {:.4} |",
            r.label, r.bytes, r.error.rel_rms, r.error.log_rms, r.error.hemi_err
        );
        for c in &r.checks {
            let _ = write!(
                s,
                " {} ({:+.4}) |",
                if c.pass { "pass" } else { "FAIL" },
                c.margin
            );
        }
        let verdict = if choice.chosen.as_deref() == Some(r.label.as_str()) {
            "**chosen**"
        } else if r.pass {
            "passes (larger)"
        } else {
            "fails"
        };
        let _ = writeln!(s, " {verdict} |");
    }
    s.push_str("\nMargins are limit − value: positive is slack, negative is the amount missed.\n");
    match (&choice.chosen, &choice.failure) {
        (Some(l), _) => {
            let _ = writeln!(
                s,
                "\nChosen: **{l}**, the smallest candidate meeting every requirement."
            );
        }
        (None, Some(f)) => {
            let _ = writeln!(s, "\n{}.", f.sentence());
        }
        (None, None) => s.push_str("\nNo candidate could be evaluated over the scene.\n"),
    }
    s
}

pub fn run(a: Args) -> Result<()> {
    let scene = load_scene(&a.scene)?;
    let work = PathBuf::from(format!("{}.compare", a.out.display()));
    let (c, dir) = comparison(a.from.as_deref(), &a.input, &work)?;
    let (evals, source) = evaluate(&c, &dir, &scene, a.input.truth.as_deref(), a.input.grid)?;
    let choice = choose(&scene, &evals);
    let (dirs, comps) = scene_grid(&scene, &c);
    let text = table(&choice, &source, dirs.len(), &comps);
    print!("{text}");
    let side = |ext: &str| PathBuf::from(format!("{}.{ext}", a.out.display()));
    std::fs::write(side("choice.md"), &text)
        .with_context(|| format!("cannot write {}", side("choice.md").display()))?;
    std::fs::write(side("choice.json"), super::report_json(&choice)?)
        .with_context(|| format!("cannot write {}", side("choice.json").display()))?;
    match (&choice.chosen, &choice.failure) {
        (Some(label), _) => {
            let r = c
                .candidates
                .iter()
                .find(|r| &r.label == label)
                .context("chosen candidate missing from the comparison")?;
            let src = dir.join(&r.file);
            std::fs::copy(&src, &a.out)
                .with_context(|| format!("cannot copy {} to {}", src.display(), a.out.display()))?;
            println!(
                "wrote {} ({label}, {} bytes, {})",
                a.out.display(),
                r.bytes,
                r.format
            );
            Ok(())
        }
        (None, Some(f)) => bail!("{}", f.sentence()),
        (None, None) => bail!("no candidate could be evaluated over the scene"),
    }
}
