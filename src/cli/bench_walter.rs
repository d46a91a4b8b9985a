//! `goniod bench walter`: Walter fit time and truth error at several sample counts, and in the
//! same run the scipy peer (`bench/walter_scipy.py`) on the same data from the same starts.
//!
//! The data are pgII-like synthetic scans (`fit::walter::synth`) of a frosted-glass-like Walter
//! material with 3% noise; the along-path spacing is chosen to reach each sample count. The
//! scans and the goniod starts go to the peer through a raw float64 file and a JSON config in
//! `--work-dir`. The cross-check evaluates both objectives at the true nonlinear parameters
//! (linear weights by NNLS) and reports their relative difference.
//!
//! End to end (files in, PARAMS.json out): the same scans are written as pab-opto files; the
//! files are read in this process through the shared reader (read time and rate), then
//! `goniod fit walter FILES --out PARAMS.json` runs as a child process and so does the peer with
//! `--files ... --out` (it reads the files and computes the weights itself). Both are timed as
//! whole processes (wall, and CPU from `getrusage(RUSAGE_CHILDREN)`); the fit's own time comes
//! from goniod's PARAMS.json.

use anyhow::{bail, Context, Result};
use goniod::bsdf::walter::{WalterModel, WalterParams};
use goniod::bsdf::{Angles, Dir, Hemisphere, Side};
use goniod::fit::metrics::score;
use goniod::fit::walter::synth::{scan, ScanPlan, SynthScan};
use goniod::fit::walter::{fit_weighted, FitOptions, Prepared};
use goniod::formats::pabopto::{self, ReadOptions, WriteFormat, WriteHeader};
use goniod::store::pabopto_io::read_files;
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
    /// Skip the end-to-end runs (files in, PARAMS.json out).
    #[arg(long)]
    pub no_e2e: bool,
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

/// Writes the scan as pab-opto BSDF files (one per set) into `dir`, replacing earlier ones.
fn write_files(dir: &Path, s: &SynthScan) -> Result<Vec<PathBuf>> {
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("cannot clear {}", dir.display()))?;
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let h = WriteHeader {
        sample_name: Some("bench walter".into()),
        format: WriteFormat::Bsdf,
    };
    let mut files = Vec::with_capacity(s.sets.len());
    for (k, set) in s.sets.iter().enumerate() {
        let p = dir.join(format!("set{k:02}.txt"));
        let f =
            std::fs::File::create(&p).with_context(|| format!("cannot create {}", p.display()))?;
        let mut w = std::io::BufWriter::new(f);
        pabopto::write(set, &h, &mut w).with_context(|| format!("cannot write {}", p.display()))?;
        w.flush()?;
        files.push(p);
    }
    Ok(files)
}

/// User + system CPU seconds of the waited-for children of this process.
fn children_cpu_seconds() -> f64 {
    // SAFETY: getrusage only writes the struct we pass; a zeroed rusage is a valid value.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut u) };
    if rc != 0 {
        return f64::NAN;
    }
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

/// Runs `cmd` to completion: (wall seconds, CPU seconds, stdout).
fn timed(cmd: &mut Command, what: &str) -> Result<(f64, f64, Vec<u8>)> {
    let c0 = children_cpu_seconds();
    let t0 = Instant::now();
    let out = cmd.output().with_context(|| format!("cannot run {what}"))?;
    let wall = t0.elapsed().as_secs_f64();
    let cpu = children_cpu_seconds() - c0;
    if !out.status.success() {
        bail!(
            "{what} failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok((wall, cpu, out.stdout))
}

/// End-to-end figures at one size.
struct E2e {
    files: usize,
    /// Samples in the files (before the fit's exclusions).
    samples: usize,
    /// Reading the files in this process through the shared reader (best of 3).
    read_s: f64,
    /// `goniod fit walter` as a whole process.
    wall: f64,
    cpu: f64,
    /// The fit's own time, from its PARAMS.json.
    fit_s: f64,
    objective: f64,
    peer: Option<PeerE2e>,
}

struct PeerE2e {
    wall: f64,
    read_s: f64,
    objective: f64,
}

/// goniod's starts for the peer: reflection, then transmission.
type Starts<'a> = (&'a [Vec<f64>], &'a [Vec<f64>]);

fn end_to_end(args: &Args, s: &SynthScan, peer: Option<(&Path, Starts<'_>)>) -> Result<E2e> {
    let dir = args.work_dir.join("files");
    let files = write_files(&dir, s)?;
    let samples = s.samples();
    let mut read_s = f64::INFINITY;
    for _ in 0..3 {
        let t = Instant::now();
        let r = read_files(&files, &ReadOptions::default())?;
        read_s = read_s.min(t.elapsed().as_secs_f64());
        let n: usize = r.iter().map(|f| f.data.set.samples.len()).sum();
        if n != samples {
            bail!("read back {n} samples, wrote {samples}");
        }
    }
    let exe = std::env::current_exe().context("cannot locate the goniod binary")?;
    let out = args.work_dir.join("PARAMS-goniod.json");
    let (wall, cpu, _) = timed(
        Command::new(&exe)
            .args(["fit", "walter"])
            .args(&files)
            .arg("--out")
            .arg(&out)
            .arg("--restarts")
            .arg(args.restarts.to_string())
            .arg("--seed")
            .arg(args.seed.to_string()),
        "goniod fit walter",
    )?;
    let params: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&out).with_context(|| format!("cannot read {}", out.display()))?,
    )?;
    let fit_s = params["fit"]["seconds"].as_f64().unwrap_or(f64::NAN);
    let objective = params["fit"]["objective"].as_f64().unwrap_or(f64::NAN);
    eprintln!(
        "goniod end to end: {} files, {samples} samples, read {:.3} s ({:.1} M samples/s), process {wall:.2} s wall, {cpu:.2} s CPU ({:.2} cores), fit {fit_s:.2} s ({:.2}x)",
        files.len(),
        read_s,
        samples as f64 / read_s / 1e6,
        cpu / wall,
        wall / fit_s
    );
    let peer = match peer {
        None => None,
        Some((python, starts)) => {
            let cfg_path = peer_config(&args.work_dir, starts)?;
            let pout = args.work_dir.join("PARAMS-scipy.json");
            let (pwall, _, stdout) = timed(
                Command::new(python)
                    .arg(&args.script)
                    .arg("--config")
                    .arg(&cfg_path)
                    .arg("--out")
                    .arg(&pout)
                    .arg("--files")
                    .args(&files),
                "the scipy peer (end to end)",
            )?;
            let v: serde_json::Value = serde_json::from_slice(&stdout)
                .with_context(|| "the peer's output is not JSON".to_string())?;
            let p = PeerE2e {
                wall: pwall,
                read_s: v["read_seconds"].as_f64().unwrap_or(f64::NAN),
                objective: v["objective"].as_f64().unwrap_or(f64::NAN),
            };
            eprintln!(
                "scipy end to end: process {pwall:.2} s wall (reading and weights {:.2} s), objective {:.9e}; goniod {:.1}x faster",
                p.read_s,
                p.objective,
                pwall / wall
            );
            Some(p)
        }
    };
    Ok(E2e {
        files: files.len(),
        samples,
        read_s,
        wall,
        cpu,
        fit_s,
        objective,
        peer,
    })
}

struct Row {
    n: usize,
    seconds: f64,
    objective: f64,
    rel_rms: f64,
    converged: bool,
    evals: usize,
    peer: Option<Peer>,
    e2e: Option<E2e>,
}

struct Peer {
    seconds: f64,
    objective: f64,
    nfev: u64,
    check_rel: f64,
    rel_rms: f64,
}

/// The peer's JSON config: options, the truth for the cross-check, and goniod's starts.
fn peer_config(dir: &Path, starts: Starts<'_>) -> Result<PathBuf> {
    let t = truth();
    let cfg = serde_json::json!({
        "exclude_above": 85.0,
        "objective": "l2",
        "check": {"alpha_r": t.alpha_r, "alpha_t": t.alpha_t, "eta": t.eta_o / t.eta_i},
        "refl_starts": starts.0,
        "trans_starts": starts.1,
    });
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let cfg_path = dir.join("config.json");
    std::fs::write(&cfg_path, serde_json::to_string_pretty(&cfg)?)?;
    Ok(cfg_path)
}

fn run_peer(
    python: &Path,
    script: &Path,
    dir: &Path,
    data: &Path,
    starts: (&[Vec<f64>], &[Vec<f64>]),
    check: f64,
) -> Result<(serde_json::Value, f64)> {
    let cfg_path = peer_config(dir, starts)?;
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

/// The benchmark's driver: per size, the fit, the peer (`scipy_peer`) and the end-to-end run
/// (`end_to_end`) in order, then the tables. Its length is the sequence of what it reports.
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
    let mut bar =
        super::progress::Progress::count("bench walter", args.sizes.len() as u64, "sizes");
    for (k, &n) in args.sizes.iter().enumerate() {
        bar.set_count(
            k as u64,
            args.sizes.len() as u64,
            &format!("fitting {n} samples"),
        );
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
        bar.note(&format!(
            "goniod: {} samples, {seconds:.2} s, objective {:.9e}, rel_rms vs truth {:.5}, converged {}, {evals} evaluations",
            f.fit.samples, f.fit.objective, sc.rel_rms, f.fit.converged
        ));
        let mut row = Row {
            n: f.fit.samples,
            seconds,
            objective: f.fit.objective,
            rel_rms: sc.rel_rms,
            converged: f.fit.converged,
            evals,
            peer: None,
            e2e: None,
        };
        if have_peer && n <= args.scipy_max {
            bar.set_count(
                k as u64,
                args.sizes.len() as u64,
                &format!("scipy peer, {n} samples"),
            );
            row.peer = Some(scipy_peer(&args, &python, &s, &f, &opts, &truth_m, &bar)?);
        }
        if !args.no_e2e {
            bar.set_count(
                k as u64,
                args.sizes.len() as u64,
                &format!("end to end, {n} samples"),
            );
            let d = &f.details[0];
            let starts = (&d.reflection.starts[..], &d.transmission.starts[..]);
            let peer = (have_peer && n <= args.scipy_max).then_some((python.as_path(), starts));
            row.e2e = Some(end_to_end(&args, &s, peer)?);
        }
        rows.push(row);
        bar.set_count(k as u64 + 1, args.sizes.len() as u64, "");
    }
    bar.finish();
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

/// The scipy peer on the same scan, from goniod's own starting points, scored against the
/// truth the same way; `check` is goniod's objective at the truth, which the peer recomputes.
fn scipy_peer(
    args: &Args,
    python: &Path,
    s: &SynthScan,
    f: &goniod::fit::walter::WalterFit,
    opts: &FitOptions,
    truth_m: &WalterModel,
    bar: &super::progress::Progress,
) -> Result<Peer> {
    let data = write_exchange(&args.work_dir, s)?;
    let prep = Prepared::new(&s.sets, &s.weights, opts)?;
    let t = truth();
    let (check, _) = prep.profile(Side::Front, t.alpha_r, t.alpha_t, t.eta_o / t.eta_i);
    let d = &f.details[0];
    let (v, check_rel) = run_peer(
        python,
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
    let prel = score(truth_m, &peer_model, &incident(), 32)
        .map(|s| s.rel_rms)
        .unwrap_or(f64::NAN);
    bar.note(&format!(
        "scipy:  {:.2} s, objective {:.9e}, rel_rms vs truth {prel:.5}, {} evaluations; check objective goniod {check:.12e} rel diff {check_rel:.1e}",
        num("seconds"),
        num("objective"),
        v["nfev"]
    ));
    Ok(Peer {
        seconds: num("seconds"),
        objective: num("objective"),
        nfev: v["nfev"].as_u64().unwrap_or(0),
        check_rel,
        rel_rms: prel,
    })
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
    if rows.iter().any(|r| r.e2e.is_some()) {
        s.push_str(&e2e_markdown(rows));
    }
    s
}

fn e2e_markdown(rows: &[Row]) -> String {
    let mut s = String::new();
    s.push_str(
        "\n### Walter end to end (files in, PARAMS.json out)\n\nThe same scans as pab-opto BSDF files \
         (one per incident direction and hemisphere). \"read\" is the shared reader in the bench's \
         process (best of 3, page cache warm); \"process\" is `goniod fit walter FILES --out \
         PARAMS.json` as a child process (wall; cores = CPU / wall); \"fit\" is the fit's own time \
         from that PARAMS.json; the peer runs `bench/walter_scipy.py --files ... --out` (it reads \
         the files and computes the weights itself; starts from goniod's grid as above).\n\n",
    );
    s.push_str("| samples | files | read s | read M samples/s | process s | cores | fit s | process / fit | goniod objective | scipy process s | scipy read+weights s | scipy objective | speed-up end to end |\n");
    s.push_str("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in rows {
        let Some(e) = &r.e2e else { continue };
        let peer = match &e.peer {
            Some(p) => format!(
                "{:.2} | {:.2} | {:.9e} | {:.0}x",
                p.wall,
                p.read_s,
                p.objective,
                p.wall / e.wall
            ),
            None => "- | - | - | -".into(),
        };
        s.push_str(&format!(
            "| {} | {} | {:.3} | {:.1} | {:.2} | {:.2} | {:.2} | {:.2} | {:.9e} | {peer} |\n",
            e.samples,
            e.files,
            e.read_s,
            e.samples as f64 / e.read_s / 1e6,
            e.wall,
            e.cpu / e.wall,
            e.fit_s,
            e.wall / e.fit_s,
            e.objective
        ));
    }
    s
}
