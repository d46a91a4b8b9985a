//! `goniod bench store`: sample ingest rate into SQLite, and database size per 100,000 samples
//! against the same samples as pab-opto text.
//!
//! Two layouts are measured on fresh database files, both through the real store settings
//! (WAL, `synchronous=NORMAL`, one `BEGIN IMMEDIATE` transaction per segment, as the engine
//! commits): the store's per-segment BLOB (`Store::commit_segment`) and batched multi-row
//! `INSERT`s into a one-row-per-sample table. The store uses the BLOB because this benchmark
//! favours it; the figures go to the "Store" section of docs/benchmarks.md.
//!
//! Given a PostgreSQL server, the same command also measures the shared database
//! (`bench_postgres`): the store's ingest there, and jobs per minute with 1, 2 and 4 workers.

use anyhow::{Context, Result};
use goniod::bsdf::{Angles, Hemisphere};
use goniod::store::codec::StoredSample;
use goniod::store::{scratch, NewScan, ScanSource, SegmentRow, Store};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `goniod bench store`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Samples to ingest per layout.
    #[arg(long, default_value_t = 1_000_000)]
    pub samples: u64,
    /// Samples per segment (one transaction each; a pgII path holds ~1,000-2,000).
    #[arg(long, default_value_t = 1500)]
    pub segment: u32,
    /// Rows per multi-row INSERT statement in the row layout.
    #[arg(long, default_value_t = 500)]
    pub batch: usize,
    /// Directory for the benchmark databases (a temporary one by default).
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Append the figures to this Markdown file's "Store" section.
    #[arg(long, default_value = "docs/benchmarks.md")]
    pub report: PathBuf,
    /// Do not write the report file.
    #[arg(long)]
    pub no_report: bool,
    /// PostgreSQL server for the shared-database figures: the same ingest on PostgreSQL, and
    /// jobs per minute with `goniod worker` processes (a fresh database on it per figure).
    /// Default: the server `GONIO_TEST_POSTGRES` names (`.ci/postgres` starts one); without
    /// either, only SQLite is measured.
    #[arg(long)]
    pub postgres: Option<String>,
    /// Worker process counts for jobs per minute, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    pub workers: Vec<u32>,
    /// Walter jobs queued per worker count.
    #[arg(long, default_value_t = 24)]
    pub jobs: u32,
}

/// Deterministic, realistic-looking samples: a detector ring with a lobe and noise.
pub(super) fn segment_samples(seg: u32, n: u32) -> Vec<StoredSample> {
    let theta = 1.5 + (seg % 30) as f64 * 3.0;
    (0..n)
        .map(|k| {
            let phi = k as f64 * 360.0 / n as f64;
            let h = (seg as u64 * 1_000_003 + k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            let noise = (h >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            let bsdf = 0.3 + 5.0 * (-((phi - 180.0) / 10.0).powi(2)).exp() + 0.01 * noise;
            StoredSample {
                seq: k,
                time_s: seg as f64 * 2.0 + k as f64 * 1e-3,
                outgoing: Angles::new(theta, phi),
                raw: 1234.5 + 100.0 * bsdf,
                range: 2 + (bsdf > 1.0) as u8,
                bsdf,
                flags: 0,
            }
        })
        .collect()
}

fn pabopto_bytes(samples: &[StoredSample]) -> usize {
    samples
        .iter()
        .map(|s| format!("{} {} {}\n", s.outgoing.theta, s.outgoing.phi, s.bsdf).len())
        .sum()
}

fn db_bytes(path: &Path) -> u64 {
    ["", "-wal", "-shm"]
        .iter()
        .map(|suf| {
            let mut p = path.as_os_str().to_owned();
            p.push(suf);
            std::fs::metadata(PathBuf::from(p))
                .map(|m| m.len())
                .unwrap_or(0)
        })
        .sum()
}

pub(super) async fn new_scan(store: &Store, total: u64) -> Result<i64> {
    Ok(store
        .create_scan(&NewScan::plain(
            "bench",
            ScanSource::Device,
            "{}",
            "running",
            total,
        ))
        .await?)
}

struct Figures {
    rate: f64,
    bytes_per_100k: f64,
}

/// Commits `segs` into scan `scan` one segment per transaction, as the run engine does, and
/// returns the wall seconds it took.
pub(super) async fn commit_segments(
    store: &Store,
    scan: i64,
    segs: &[Vec<StoredSample>],
) -> Result<f64> {
    let t = Instant::now();
    for (i, s) in segs.iter().enumerate() {
        let row = SegmentRow {
            seg_index: i as u32,
            block: 0,
            pass: "coarse",
            incident: Angles::new(0.0, 0.0),
            hemisphere: Hemisphere::Reflection,
            det_theta: Some(10.0),
            det_phi_from: Some(0.0),
            det_phi_to: Some(360.0),
            points: s.len() as u32,
            lamp_monitor: Some(1e-6),
        };
        store.commit_segment(scan, None, &row, s).await?;
    }
    Ok(t.elapsed().as_secs_f64())
}

async fn bench_blob(path: &Path, segs: &[Vec<StoredSample>], total: u64) -> Result<Figures> {
    let store = Store::open(path).await?;
    let scan = new_scan(&store, total).await?;
    let secs = commit_segments(&store, scan, segs).await?;
    store.checkpoint().await?;
    store.close().await;
    Ok(Figures {
        rate: total as f64 / secs,
        bytes_per_100k: db_bytes(path) as f64 * 1e5 / total as f64,
    })
}

async fn bench_rows(
    path: &Path,
    segs: &[Vec<StoredSample>],
    total: u64,
    batch: usize,
) -> Result<Figures> {
    let store = Store::open(path).await?;
    let scan = new_scan(&store, total).await?;
    store.create_row_layout().await?;
    let t = Instant::now();
    for (i, s) in segs.iter().enumerate() {
        store.insert_row_layout(scan, i as i64, s, batch).await?;
    }
    let secs = t.elapsed().as_secs_f64();
    store.checkpoint().await?;
    store.close().await;
    Ok(Figures {
        rate: total as f64 / secs,
        bytes_per_100k: db_bytes(path) as f64 * 1e5 / total as f64,
    })
}

pub fn run(a: Args) -> Result<()> {
    let tmp;
    let dir = match &a.dir {
        Some(d) => {
            std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
            d.clone()
        }
        None => {
            tmp = tempfile_dir()?;
            tmp.clone()
        }
    };
    let per = a.segment.max(1);
    let n_segs = a.samples.div_ceil(per as u64).max(1) as u32;
    let segs: Vec<Vec<StoredSample>> = (0..n_segs)
        .map(|i| {
            let left = a.samples - i as u64 * per as u64;
            segment_samples(i, (left.min(per as u64)) as u32)
        })
        .collect();
    let total: u64 = segs.iter().map(|s| s.len() as u64).sum();
    let text_per_100k =
        segs.iter().map(|s| pabopto_bytes(s)).sum::<usize>() as f64 * 1e5 / total as f64;
    let rt = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    let (blob, rows) = rt.block_on(async {
        let b = dir.join("bench-blob.db");
        let r = dir.join("bench-rows.db");
        for p in [&b, &r] {
            for suf in ["", "-wal", "-shm"] {
                let mut s = p.as_os_str().to_owned();
                s.push(suf);
                let _ = std::fs::remove_file(PathBuf::from(s));
            }
        }
        let blob = bench_blob(&b, &segs, total).await?;
        let rows = bench_rows(&r, &segs, total, a.batch).await?;
        anyhow::Ok((blob, rows))
    })?;
    let cpu = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let mut text = format!(
        "\n## Store\n\n`goniod bench store --samples {} --segment {} --batch {}` ({} segments, \
         release build, {cpu} CPUs, database on {}).\n\n\
         | layout | ingest (samples/s) | DB bytes per 100,000 samples |\n|---|---|---|\n\
         | per-segment BLOB (the store's) | {:.0} | {:.0} |\n\
         | multi-row INSERT, {} rows/statement | {:.0} | {:.0} |\n\
         | pab-opto text (theta phi value only) | - | {:.0} |\n\n\
         Target: >= 500,000 samples/s. One `BEGIN IMMEDIATE` transaction per segment, WAL, \
         `synchronous=NORMAL`. The BLOB also keeps raw counts, range, time, sequence and flags \
         that the pab-opto text cannot hold.\n",
        total,
        per,
        a.batch,
        n_segs,
        dir.display(),
        blob.rate,
        blob.bytes_per_100k,
        a.batch,
        rows.rate,
        rows.bytes_per_100k,
        text_per_100k
    );
    let server = a.postgres.clone().or_else(scratch::server);
    if let Some(server) = server {
        let plan = super::bench_postgres::Plan {
            server: &server,
            workers: &a.workers,
            jobs: a.jobs,
        };
        let (pg, jobs) = super::bench_postgres::measure(&rt, &plan, &segs)?;
        text.push_str(&shared_section(&a, n_segs, per, blob.rate, pg, &jobs));
    }
    print!("{text}");
    if !a.no_report {
        if let Some(parent) = a.report.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)?;
        }
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&a.report)
            .with_context(|| format!("cannot write {}", a.report.display()))?;
        f.write_all(text.as_bytes())?;
    }
    Ok(())
}

/// The shared-database subsection: ingest on both databases, then jobs per minute.
fn shared_section(
    a: &Args,
    n_segs: u32,
    per: u32,
    sqlite_rate: f64,
    pg: (f64, f64),
    jobs: &[super::bench_postgres::JobsRow],
) -> String {
    let workers: Vec<String> = a.workers.iter().map(|w| w.to_string()).collect();
    format!(
        "\n### Shared database (PostgreSQL)\n\n`goniod bench store --samples {} --segment {per} \
         --postgres URL --workers {} --jobs {}` (the PostgreSQL server on the same machine).\n\n\
         | database | ingest (samples/s) | segments/s |\n|---|---|---|\n\
         | SQLite (file, WAL) | {sqlite_rate:.0} | {:.0} |\n\
         | PostgreSQL | {:.0} | {:.0} |\n\n\
         Ingest: {n_segs} segments of up to {per} samples, one transaction per segment (the run \
         engine's checkpoint), one after the other.\n\n{}",
        a.samples,
        workers.join(","),
        a.jobs,
        sqlite_rate / per as f64,
        pg.1,
        pg.0,
        super::bench_postgres::jobs_table(a.jobs, jobs)
    )
}

fn tempfile_dir() -> Result<PathBuf> {
    let d = std::env::temp_dir().join(format!("goniod-bench-store-{}", std::process::id()));
    std::fs::create_dir_all(&d).with_context(|| format!("cannot create {}", d.display()))?;
    Ok(d)
}
