//! `goniod serve`: the daemon. Device, run engine, job workers and REST API in one process.
//!
//! With no configuration it uses the compiled-in defaults: a simulated pgII spawned beside
//! this executable and an SQLite file under `./data/`.

use anyhow::{Context, Result};
use goniod::api::{self, AppState};
use goniod::config::{Config, LogFormat};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

/// Arguments of `goniod serve`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A TOML file overriding the defaults (GONIOD_* environment variables override both).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

fn init_tracing(format: LogFormat) {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    let _ = match format {
        LogFormat::Json => builder.json().try_init(),
        LogFormat::Human => builder.try_init(),
    };
}

/// Resolves on SIGINT or SIGTERM.
async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
    tracing::info!("shutdown requested");
}

pub fn run(args: Args) -> Result<()> {
    let config = Config::load(args.config.as_deref())?;
    init_tracing(config.log_format);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .worker_threads(2)
        .thread_name("goniod-api")
        .build()
        .context("cannot start the async runtime")?;
    rt.block_on(serve(config))
}

async fn serve(config: Config) -> Result<()> {
    let listener = tokio::net::TcpListener::bind(config.listen)
        .await
        .with_context(|| format!("cannot listen on {} (key `listen`)", config.listen))?;
    let addr = listener.local_addr()?;
    let state = AppState {
        config: Arc::new(config),
        events: Default::default(),
        started: Instant::now(),
    };
    let app = api::router(state);
    // Tests and scripts read this exact line to find a port chosen by the OS.
    println!("listening on http://{addr}");
    tracing::info!("listening on http://{addr}");
    axum::serve(listener, app)
        .with_graceful_shutdown(shutdown_signal())
        .await
        .context("server failed")?;
    tracing::info!("stopped");
    Ok(())
}
