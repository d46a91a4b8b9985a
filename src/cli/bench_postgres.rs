//! The shared-database half of `goniod bench store`: jobs per minute with 1, 2 and 4
//! `goniod worker` processes fitting small real Walter jobs from one PostgreSQL queue, and the
//! scan ingest rate (one transaction per segment, as the run engine commits) on PostgreSQL, for
//! the table beside SQLite's.
//!
//! Each figure gets a fresh database on the server (`scratch::create_database`). The scan the
//! jobs fit is measured first through `goniod scan run --sim` into that database, as a lab's
//! instrument would.

use anyhow::{bail, Context, Result};
use goniod::jobs::Queue;
use goniod::store::codec::StoredSample;
use goniod::store::{scratch, Store};
use std::io::BufRead;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The options of every benchmark job: a small real Walter fit.
const JOB_OPTIONS: &str = r#"{"restarts": 1}"#;

/// The plan of the scan the jobs fit: two incidences, reflection, coarse paths.
const PLAN: &str = r#"{"incident": [{"theta": 0, "phi": 0}, {"theta": 30, "phi": 0}],
    "hemispheres": ["reflection"], "path_spacing_deg": 8.0, "step_deg": 1.0}"#;

fn goniod_exe() -> Result<PathBuf> {
    std::env::current_exe().context("cannot find the goniod executable")
}

/// A `goniod worker` process, killed when dropped. Its stdout stays open (a worker writing to
/// a closed pipe would die of it).
struct WorkerProcess {
    child: Child,
    _stdout: std::io::BufReader<std::process::ChildStdout>,
}

impl WorkerProcess {
    fn start(db: &str) -> Result<WorkerProcess> {
        let mut child = Command::new(goniod_exe()?)
            .args(["worker", "--database", db, "--workers", "1"])
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .context("cannot start goniod worker")?;
        let mut out = std::io::BufReader::new(child.stdout.take().context("worker stdout")?);
        let mut line = String::new();
        out.read_line(&mut line)
            .context("reading the worker's first line")?;
        if !line.starts_with("worker ready") {
            let _ = child.kill();
            let _ = child.wait();
            bail!("goniod worker did not get ready: {line:?}");
        }
        Ok(WorkerProcess {
            child,
            _stdout: out,
        })
    }
}

impl Drop for WorkerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Measures the jobs' scan into `db` with the simulator, as an instrument would, and returns
/// its id.
fn measure_scan(rt: &tokio::runtime::Runtime, db: &str) -> Result<i64> {
    let dir = std::env::temp_dir().join(format!("goniod-bench-pg-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let plan = dir.join("plan.json");
    std::fs::write(&plan, PLAN)?;
    let out = Command::new(goniod_exe()?)
        .current_dir(&dir)
        .args(["scan", "run"])
        .arg(&plan)
        .args(["--sim", "--material", "bench paper", "--database", db])
        .args(["--sim-arg=--speed=1000", "--sim-arg=--seed=7"])
        .stdin(Stdio::null())
        .output()
        .context("cannot run goniod scan run")?;
    let _ = std::fs::remove_dir_all(&dir);
    if !out.status.success() {
        bail!(
            "goniod scan run failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    rt.block_on(async {
        let store = Store::open(db).await?;
        let scans = store.scans().await?;
        store.close().await;
        scans
            .iter()
            .find(|s| s.state == "done")
            .map(|s| s.id)
            .context("goniod scan run left no finished scan")
    })
}

/// Jobs per minute with `workers` worker processes: every job is queued at once, and the
/// clock runs until the last is done.
async fn jobs_per_minute(db: &str, scan: i64, workers: u32, jobs: u32) -> Result<(f64, f64)> {
    let store = Store::open(db).await?;
    let queue = Queue::new(store.clone());
    let procs: Vec<WorkerProcess> = (0..workers)
        .map(|_| WorkerProcess::start(db))
        .collect::<Result<_>>()?;
    let options: serde_json::Value = serde_json::from_str(JOB_OPTIONS)?;
    let t = Instant::now();
    let mut ids = Vec::new();
    for _ in 0..jobs {
        ids.push(queue.enqueue("walter", &[scan], &options, 3).await?);
    }
    loop {
        let list = queue.list().await?;
        let mine: Vec<_> = list.iter().filter(|j| ids.contains(&j.id)).collect();
        if let Some(f) = mine.iter().find(|j| j.state == "failed") {
            bail!("benchmark job {} failed: {:?}", f.id, f.error);
        }
        if mine.iter().all(|j| j.state == "done") {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let secs = t.elapsed().as_secs_f64();
    drop(procs);
    store.close().await;
    Ok((jobs as f64 * 60.0 / secs, secs))
}

/// Segments and samples committed per second into a fresh database `db`.
async fn ingest(db: &str, segs: &[Vec<StoredSample>]) -> Result<(f64, f64)> {
    let store = Store::open(db).await?;
    let total: u64 = segs.iter().map(|s| s.len() as u64).sum();
    let scan = super::bench_store::new_scan(&store, total).await?;
    let secs = super::bench_store::commit_segments(&store, scan, segs).await?;
    store.close().await;
    Ok((segs.len() as f64 / secs, total as f64 / secs))
}

/// What the shared-database half measures.
pub(super) struct Plan<'a> {
    /// The PostgreSQL server; a fresh database is made on it per figure.
    pub server: &'a str,
    /// Worker process counts.
    pub workers: &'a [u32],
    /// Walter jobs per worker count.
    pub jobs: u32,
}

/// Jobs per minute for one worker count: (workers, jobs per minute, wall seconds).
pub(super) type JobsRow = (u32, f64, f64);

/// PostgreSQL ingest of `segs` (segments/s, samples/s) and jobs per minute per worker count.
pub(super) fn measure(
    rt: &tokio::runtime::Runtime,
    plan: &Plan<'_>,
    segs: &[Vec<StoredSample>],
) -> Result<((f64, f64), Vec<JobsRow>)> {
    if plan.workers.is_empty() || plan.workers.iter().any(|&w| w == 0 || w > 32) {
        bail!("--workers: counts must be 1..=32, got {:?}", plan.workers);
    }
    let pg = rt.block_on(async {
        let url = scratch::create_database(plan.server, "bench_ingest").await?;
        ingest(&url, segs).await
    })?;
    let mut rows = Vec::new();
    for &w in plan.workers {
        let db = rt.block_on(scratch::create_database(plan.server, "bench_jobs"))?;
        let scan = measure_scan(rt, &db)?;
        let (per_min, secs) = rt.block_on(jobs_per_minute(&db, scan, w, plan.jobs))?;
        eprintln!("{w} worker(s): {} jobs in {secs:.1} s", plan.jobs);
        rows.push((w, per_min, secs));
    }
    Ok((pg, rows))
}

/// The jobs-per-minute table in Markdown.
pub(super) fn jobs_table(jobs: u32, rows: &[JobsRow]) -> String {
    let base = rows.first().map_or(1.0, |r| r.1);
    let mut text = String::from(
        "| `goniod worker` processes | jobs | wall (s) | jobs per minute | vs 1 worker |\n|---|---|---|---|---|\n",
    );
    for (w, per_min, secs) in rows {
        text.push_str(&format!(
            "| {w} | {jobs} | {secs:.1} | {per_min:.1} | {:.2}x |\n",
            per_min / base
        ));
    }
    text.push_str(&format!(
        "\nJobs: Walter fits (`{JOB_OPTIONS}`) of one simulated scan (`goniod scan run --sim`, two \
         incidences, reflection, coarse paths), queued at once; each worker process runs one job at \
         a time.\n"
    ));
    text
}
