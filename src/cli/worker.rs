//! `goniod worker`: fit workers and nothing else (no device, no API), for the hosts that share
//! a lab's PostgreSQL database with its daemons.
//!
//! Each worker claims a job (PostgreSQL skips rows other workers are claiming), renews its
//! lease by heartbeat, and stores its model in the transaction that ends the job, only while
//! its lease still holds, so a worker that was cut off and comes back late adds nothing. A
//! worker killed mid-job leaves its lease to expire; any other worker then takes the job over
//! as its next attempt. Losing the database is waited out: claims retry with back-off, and
//! the pool reconnects.
//!
//! SIGINT or SIGTERM stops claiming, gives the running jobs back to the queue (their attempt
//! not counted) and exits.

use anyhow::{Context, Result};
use goniod::events::EventHub;
use goniod::jobs::fits::{FitRunner, KINDS};
use goniod::jobs::{self, Loader, Queue, WorkerConfig};
use goniod::store::{Locator, Store};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::watch;

/// Arguments of `goniod worker`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The database whose queue to work: `postgres://user@host:5432/goniod` (or an SQLite file
    /// that no daemon is serving).
    #[arg(long)]
    pub database: String,
    /// Jobs run at once (each takes one CPU-bound job at a time).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub workers: u32,
    /// Job kinds to take, comma separated (default: every kind).
    #[arg(long, value_delimiter = ',')]
    pub kinds: Vec<String>,
    /// Seconds a claim lasts without a heartbeat (renewed every third of it).
    #[arg(long, default_value_t = 30.0)]
    pub lease_s: f64,
}

pub fn run(a: Args) -> Result<()> {
    for k in &a.kinds {
        if !KINDS.contains(&k.as_str()) {
            anyhow::bail!("--kinds: unknown job kind {k:?}; expected some of {KINDS:?}");
        }
    }
    if !(a.lease_s.is_finite() && a.lease_s >= 1.0) {
        anyhow::bail!("--lease-s must be at least 1 second, got {}", a.lease_s);
    }
    init_tracing();
    goniod::jobs::worker::init_fit_threads();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .worker_threads(2)
        .thread_name("goniod-worker")
        .build()
        .context("cannot start the async runtime")?;
    let r = rt.block_on(work(a));
    rt.shutdown_timeout(Duration::from_millis(500));
    r
}

fn init_tracing() {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .try_init();
}

async fn work(a: Args) -> Result<()> {
    let locator = Locator::parse(&a.database);
    let shown = locator.display();
    let store = Store::connect(&locator, a.workers + 2)
        .await
        .with_context(|| format!("--database {shown}"))?;
    let queue = Queue::new(store.clone());
    let loader: Loader = Arc::new(|store: Store, ids: Vec<i64>| {
        Box::pin(async move { jobs::data::load_sets(&store, &ids).await })
    });
    let (stop_tx, stop_rx) = watch::channel(false);
    let workers = jobs::spawn_workers(
        queue,
        Arc::new(FitRunner::default()),
        loader,
        EventHub::default(),
        WorkerConfig {
            workers: a.workers as usize,
            lease_s: a.lease_s,
            kinds: a.kinds.clone(),
            ..WorkerConfig::default()
        },
        stop_rx,
    );
    let kinds = if a.kinds.is_empty() {
        "every kind".to_string()
    } else {
        a.kinds.join(",")
    };
    tracing::info!(database = %shown, workers = a.workers, %kinds, "worker ready");
    // Tests and scripts read this line to know the worker is up.
    println!("worker ready: {} x {kinds} on {shown}", a.workers);
    shutdown_signal().await;
    let _ = stop_tx.send(true);
    let _ = tokio::time::timeout(
        Duration::from_secs(10),
        futures::future::join_all(workers.handles),
    )
    .await;
    store.close().await;
    Ok(())
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
    tracing::info!("shutdown requested");
}
