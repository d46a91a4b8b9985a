//! `goniod bench walter`: Walter fit time and truth error at several sample counts, and in the
//! same run the scipy peer (`bench/walter_scipy.py`) on the same data from the same starts.
//!
//! The data are pgII-like synthetic scans (`fit::walter::synth`) of a frosted-glass-like Walter
//! material with 3% noise; the along-path spacing is chosen to reach each sample count. The
//! scans and the goniod starts go to the peer through a raw float64 file and a JSON config in
//! `--work-dir`. The cross-check evaluates both objectives at the true nonlinear parameters
//! (linear weights by NNLS) and reports their relative difference.

use anyhow::{bail, Context, Result};
use goniod::bsdf::walter::{WalterModel, WalterParams};
use goniod::bsdf::{Angles, Dir, Hemisphere, Side};
use goniod::fit::metrics::score;
use goniod::fit::walter::synth::{scan, ScanPlan, SynthScan};
use goniod::fit::walter::{fit_weighted, FitOptions, Prepared};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// Arguments of `goniod bench walter`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Sample counts to benchmark.
    #[arg(long, value_delimiter = ',', default_value = "100000,1000000,4000000")]
    pub sizes: Vec<usize>,
    /// Python of the peer's venv (numpy + scipy); default target/bench-venv/bin/python.
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// The peer script.
    #[arg(long, default_value = "bench/walter_scipy.py")]
    pub script: PathBuf,
    /// Skip the peer above this many samples.
    #[arg(long, default_value_t = 4_000_000)]
    pub scipy_max: usize,
    /// Where the exchange files go.
    #[arg(long, default_value = "target/bench-walter")]
    pub work_dir: PathBuf,
    /// Append the results as a "Walter fit" section to this markdown file.
    #[arg(long)]
    pub docs: Option<PathBuf>,
    #[arg(long, default_value_t = 4)]
    pub restarts: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

fn truth() -> WalterParams {
    WalterParams {
        kd: 0.05,
        ksr: 1.0,
        f0r: 0.04,
        alpha_r: 0.2,
        kst: 0.85,
        eta_i: 1.0,
        eta_o: 1.5,
        f0t: 0.04,
        alpha_t: 0.3,
    }
}

fn incident() -> Vec<Dir> {
    [0.0, 15.0, 30.0, 45.0, 60.0, 75.0]
        .iter()
        .map(|&t| Angles::new(t, 0.0).dir())
        .collect()
}

fn plan(along: f64, seed: u64) -> ScanPlan {
    ScanPlan {
        incident: incident(),
        hemispheres: vec![Hemisphere::Reflection, Hemisphere::Transmission],
        path_spacing_deg: 3.0,
        along_deg: along,
        peak_patch: Some((3.0, 0.1)),
        patch_eta: 1.5,
        blind_deg: 3.0,
        max_theta_deg: 88.0,
        noise: 0.03,
        seed,
    }
}

/// A scan of about `n` samples: the ring samples scale as 1/along, so two corrections suffice.
pub(crate) fn scan_of_size(n: usize, seed: u64) -> SynthScan {
    let model = WalterModel::both_sides(truth());
    let mut along = 0.2;
    let patch = scan(
        &model,
        &ScanPlan {
            path_spacing_deg: 1e9,
            ..plan(along, seed)
        },
    )
    .samples();
    let mut s = scan(&model, &plan(along, seed));
    for _ in 0..2 {
        let rings = (s.samples() - patch).max(1) as f64;
        let want = (n as f64 - patch as f64).max(1000.0);
        along *= rings / want;
        s = scan(&model, &plan(along, seed));
    }
    s
}

fn write_exchange(dir: &Path, s: &SynthScan) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let path = dir.join("samples.f64");
    let mut buf = Vec::with_capacity(s.samples() * 64);
    for (set, w) in s.sets.iter().zip(&s.weights) {
        let i = set.incident.vec();
        for (x, &wsa) in set.samples.iter().zip(w) {
            let o = x.outgoing.vec();
            for v in [i.x, i.y, i.z, o.x, o.y, o.z, x.value, wsa] {
                buf.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    std::fs::write(&path, buf).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

struct Row {
    n: usize,
    seconds: f64,
    objective: f64,
    rel_rms: f64,
    converged: bool,
    evals: usize,
    peer: Option<Peer>,
}

struct Peer {
    seconds: f64,
    objective: f64,
    nfev: u64,
    check_rel: f64,
    rel_rms: f64,
}

fn run_peer(
    python: &Path,
    script: &Path,
    dir: &Path,
    data: &Path,
    starts: (&[Vec<f64>], &[Vec<f64>]),
    check: f64,
) -> Result<(serde_json::Value, f64)> {
    let t = truth();
    let cfg = serde_json::json!({
        "exclude_above": 85.0,
        "objective": "l2",
        "check": {"alpha_r": t.alpha_r, "alpha_t": t.alpha_t, "eta": t.eta_o / t.eta_i},
        "refl_starts": starts.0,
        "trans_starts": starts.1,
    });
    let cfg_path = dir.join("config.json");
    std::fs::write(&cfg_path, serde_json::to_string_pretty(&cfg)?)?;
    let out = Command::new(python)
        .arg(script)
        .arg("--data")
        .arg(data)
        .arg("--config")
        .arg(&cfg_path)
        .output()
        .with_context(|| format!("cannot run {} {}", python.display(), script.display()))?;
    if !out.status.success() {
        bail!(
            "scipy peer failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).with_context(|| {
        format!(
            "peer output is not JSON: {}",
            String::from_utf8_lossy(&out.stdout)
        )
    })?;
    let c = v["check_objective"].as_f64().unwrap_or(f64::NAN);
    Ok((v, ((c - check) / check).abs()))
}

pub fn run(args: Args) -> Result<()> {
    let python = args
        .python
        .clone()
        .unwrap_or_else(|| PathBuf::from("target/bench-venv/bin/python"));
    let have_peer = python.exists() && args.script.exists();
    if !have_peer {
        eprintln!(
            "note: scipy peer not run ({} or {} missing; see bench/requirements-walter.txt)",
            python.display(),
            args.script.display()
        );
    }
    let truth_m = WalterModel {
        front: Some(truth()),
        back: None,
    };
    let opts = FitOptions {
        restarts: args.restarts,
        seed: args.seed,
        ..FitOptions::default()
    };
    let mut rows = Vec::new();
    for &n in &args.sizes {
        let s = scan_of_size(n, args.seed);
        let t0 = Instant::now();
        let f = fit_weighted(&s.sets, &s.weights, &opts)?;
        let seconds = t0.elapsed().as_secs_f64();
        let sc = score(&truth_m, &f.model(), &incident(), 32)?;
        let evals: usize = f
            .details
            .iter()
            .map(|d| d.reflection.evals + d.transmission.evals)
            .sum();
        eprintln!(
            "goniod: {} samples, {seconds:.2} s, objective {:.9e}, rel_rms vs truth {:.5}, converged {}, {evals} evaluations",
            f.fit.samples, f.fit.objective, sc.rel_rms, f.fit.converged
        );
        let mut row = Row {
            n: f.fit.samples,
            seconds,
            objective: f.fit.objective,
            rel_rms: sc.rel_rms,
            converged: f.fit.converged,
            evals,
            peer: None,
        };
        if have_peer && n <= args.scipy_max {
            let data = write_exchange(&args.work_dir, &s)?;
            let prep = Prepared::new(&s.sets, &s.weights, &opts)?;
            let t = truth();
            let (check, _) = prep.profile(Side::Front, t.alpha_r, t.alpha_t, t.eta_o / t.eta_i);
            let d = &f.details[0];
            let (v, check_rel) = run_peer(
                &python,
                &args.script,
                &args.work_dir,
                &data,
                (&d.reflection.starts, &d.transmission.starts),
                check,
            )?;
            let num = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
            // Score the peer's parameters the same way.
            let eta = num("eta");
            let f0t = ((eta - 1.0) / (eta + 1.0)).powi(2);
            let ksr = num("a") + num("b");
            let pp = WalterParams {
                kd: num("kd"),
                ksr,
                f0r: if ksr > 0.0 { num("a") / ksr } else { 0.0 },
                alpha_r: num("alpha_r"),
                kst: num("K") / (1.0 - f0t),
                eta_i: 1.0,
                eta_o: eta,
                f0t,
                alpha_t: num("alpha_t"),
            };
            let peer_model = WalterModel {
                front: Some(pp),
                back: None,
            };
            let prel = score(&truth_m, &peer_model, &incident(), 32)
                .map(|s| s.rel_rms)
                .unwrap_or(f64::NAN);
            eprintln!(
                "scipy:  {:.2} s, objective {:.9e}, rel_rms vs truth {prel:.5}, {} evaluations; check objective goniod {check:.12e} rel diff {check_rel:.1e}",
                num("seconds"),
                num("objective"),
                v["nfev"]
            );
            row.peer = Some(Peer {
                seconds: num("seconds"),
                objective: num("objective"),
                nfev: v["nfev"].as_u64().unwrap_or(0),
                check_rel,
                rel_rms: prel,
            });
        }
        rows.push(row);
    }
    let table = markdown(&rows, &args);
    println!("{table}");
    if let Some(docs) = &args.docs {
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(docs)
            .with_context(|| format!("cannot open {}", docs.display()))?;
        writeln!(f, "\n{table}")?;
        eprintln!("appended to {}", docs.display());
    }
    Ok(())
}

fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|x| x.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    format!("{cpu}, {threads} threads")
}

fn markdown(rows: &[Row], args: &Args) -> String {
    let mut s = String::new();
    s.push_str("## Walter fit\n\n");
    s.push_str(&format!(
        "`goniod bench walter --sizes {}` (release build; {}). Synthetic pgII-like scans of a \
         frosted-glass Walter material (6 incident directions, 3 degree paths, 0.1 degree peak \
         patches, 3% noise), solid-angle weights from the sampling, Ngan L2, {} restarts. \
         Truth error is `rel_rms` against the true model (32x32 grid). The scipy peer \
         (`bench/walter_scipy.py`, `least_squares` + `nnls`, vectorised numpy) runs on the same \
         samples from goniod's grid starts; \"check\" is the relative difference of the two \
         objectives at the true nonlinear parameters.\n\n",
        args.sizes
            .iter()
            .map(|n| n.to_string())
            .collect::<Vec<_>>()
            .join(","),
        machine(),
        args.restarts
    ));
    s.push_str("| samples | goniod s | goniod objective | goniod rel_rms | converged | evals | scipy s | scipy objective | scipy rel_rms | scipy nfev | speed-up | check |\n");
    s.push_str("|---:|---:|---:|---:|:-:|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in rows {
        let peer = match &r.peer {
            Some(p) => format!(
                "{:.2} | {:.9e} | {:.5} | {} | {:.0}x | {:.1e}",
                p.seconds,
                p.objective,
                p.rel_rms,
                p.nfev,
                p.seconds / r.seconds,
                p.check_rel
            ),
            None => "- | - | - | - | - | -".into(),
        };
        s.push_str(&format!(
            "| {} | {:.2} | {:.9e} | {:.5} | {} | {} | {peer} |\n",
            r.n, r.seconds, r.objective, r.rel_rms, r.converged, r.evals
        ));
    }
    s
}
