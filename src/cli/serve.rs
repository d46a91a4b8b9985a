//! `goniod serve`: the daemon. Device, run engine, job workers and REST API in one process.
//!
//! With no configuration it uses the compiled-in defaults: a simulated pgII (the `gonio-sim`
//! binary beside this executable, reached over a real pseudo-terminal through the same serial
//! driver as hardware) and an SQLite file under `./data/`.
//!
//! Shutdown on SIGINT/SIGTERM is graceful: the HTTP server stops accepting, the engine leaves
//! at the next checkpoint (a running scan is resumed at the next start), and running jobs are
//! released back to the queue.

use anyhow::{Context, Result};
use goniod::acquisition::connect::{connect_serial, sim_next_to, SimProcess};
use goniod::acquisition::engine::{Engine, EngineConfig, EngineHandle, Mode};
use goniod::acquisition::kinematics::InstrumentModel;
use goniod::api::events::{EventHub, EventKind};
use goniod::api::{self, AppState};
use goniod::config::{Config, DeviceKind, LogFormat};
use goniod::device::driver::{Driver, DriverConfig};
use goniod::device::transport::TcpTransport;
use goniod::device::Goniometer;
use goniod::jobs::fits::FitRunner;
use goniod::jobs::{self, Loader, Queue, WorkerConfig};
use goniod::store::Store;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::watch;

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
    // The fits' data-parallel threads run at background priority (see jobs::worker).
    let _ = rayon::ThreadPoolBuilder::new()
        .thread_name(|i| format!("goniod-fit-{i}"))
        .start_handler(|_| goniod::jobs::worker::lower_thread_priority())
        .build_global();
    // The API's runtime threads run a little below acquisition (see jobs::worker::API_NICE);
    // the main thread, which creates the acquisition runtime, stays at nice 0.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .worker_threads(2)
        .thread_name("goniod")
        .on_thread_start(|| goniod::jobs::worker::set_thread_nice(goniod::jobs::worker::API_NICE))
        .build()
        .context("cannot start the async runtime")?;
    let result = rt.block_on(serve(config));
    // Abandon anything still blocked (a serial read on a dead device) instead of waiting forever.
    rt.shutdown_timeout(Duration::from_secs(5));
    result
}

/// The device, and the simulator process behind it when simulated.
async fn open_device(config: &Config) -> Result<(Arc<dyn Goniometer>, Option<SimProcess>)> {
    let d = &config.device;
    match d.kind {
        DeviceKind::Simulated => {
            let exe = std::env::current_exe().context("cannot locate the goniod executable")?;
            let sim_exe = sim_next_to(&exe);
            let args = vec![
                "--material".to_string(),
                d.material.clone(),
                "--seed".to_string(),
                d.seed.to_string(),
                "--speed".to_string(),
                d.speed.to_string(),
            ];
            let sim = SimProcess::spawn(&sim_exe, &args).with_context(|| {
                format!("device.kind = simulated: starting {}", sim_exe.display())
            })?;
            let driver = connect_serial(&sim.pty, d.baud)
                .await
                .with_context(|| format!("simulated device on {}", sim.pty))?;
            tracing::info!(pty = %sim.pty, material = %d.material, seed = d.seed, speed = d.speed, "simulated pgII started");
            Ok((Arc::new(driver), Some(sim)))
        }
        DeviceKind::Serial => {
            let driver = connect_serial(&d.port, d.baud)
                .await
                .with_context(|| format!("device.port = {}", d.port))?;
            Ok((Arc::new(driver), None))
        }
        DeviceKind::Tcp => {
            let t = TcpTransport {
                addr: d.address.clone(),
            };
            let driver = Driver::connect(Box::new(t), DriverConfig::default())
                .await
                .with_context(|| format!("device.address = {}", d.address))?;
            Ok((Arc::new(driver), None))
        }
    }
}

/// Publishes a `scan` event at every engine progress update.
fn bridge_progress(
    state: AppState,
    mut rx: watch::Receiver<Option<goniod::acquisition::engine::Progress>>,
) {
    tokio::spawn(async move {
        let mut last = (0i64, String::new(), u64::MAX);
        while rx.changed().await.is_ok() {
            let p = rx.borrow().clone();
            let Some(p) = p else { continue };
            let key = (p.scan, p.state.as_str().to_string(), p.done);
            if key == last {
                continue;
            }
            last = key;
            if let Ok(rec) = state.store.scan(p.scan).await {
                let v = api::scans::view(&state, rec).await;
                state.events.publish(EventKind::Scan, &v);
            }
        }
    });
}

/// Publishes a `device` event whenever the device reports one.
fn bridge_device(state: AppState, dev: Arc<dyn Goniometer>) {
    let mut rx = dev.subscribe();
    tokio::spawn(async move {
        loop {
            match rx.recv().await {
                Ok(ev) => {
                    tracing::debug!(?ev, "device event");
                    let v = api::device::view(&state).await;
                    state.events.publish(EventKind::Device, &v);
                }
                Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => continue,
                Err(_) => return,
            }
        }
    });
}

/// Owns the acquisition runtime and shuts it down without blocking when dropped, which is
/// the only way a runtime may end inside another runtime's task (early returns included).
struct AcquisitionRuntime(Option<tokio::runtime::Runtime>);

impl AcquisitionRuntime {
    fn rt(&self) -> &tokio::runtime::Runtime {
        // Present from construction until drop.
        self.0.as_ref().expect("acquisition runtime present")
    }
}

impl Drop for AcquisitionRuntime {
    fn drop(&mut self) {
        if let Some(rt) = self.0.take() {
            rt.shutdown_background();
        }
    }
}

async fn serve(config: Config) -> Result<()> {
    let store = Store::open(&config.database)
        .await
        .with_context(|| format!("database = {}", config.database.display()))?;
    let queue = Queue::new(store.clone());
    let requeued = queue.requeue_expired().await?;
    if requeued > 0 {
        tracing::warn!(
            requeued,
            "jobs whose lease expired while goniod was down are queued again"
        );
    }
    let events = EventHub::default();

    // Acquisition gets a runtime (and OS thread) of its own: the driver's I/O tasks and the run
    // engine are spawned there, so 200 API readers on the main runtime cannot delay a sweep.
    let acq = AcquisitionRuntime(Some(
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("goniod-acquisition")
            .enable_all()
            .build()
            .context("cannot start the acquisition runtime")?,
    ));
    let acq_rt = acq.rt();
    let dev_config = config.clone();
    let opened = acq_rt
        .spawn(async move { open_device(&dev_config).await })
        .await
        .context("the device task failed")?;
    let (device, sim, device_error) = match opened {
        Ok((d, s)) => (Some(d), s, None),
        Err(e) => {
            tracing::error!(error = %format!("{e:#}"), "the device is not available; the API runs without it");
            (None, None, Some(format!("{e:#}")))
        }
    };
    let instrument = device
        .as_deref()
        .map(InstrumentModel::of_device)
        .unwrap_or_else(|| goniod::acquisition::duration::offline_instrument(&config.device).0);
    // The engine writes through connections of its own: on the shared pool its checkpoint
    // commits queued behind every API reader waiting for one of the pool's connections.
    let engine_store = if device.is_some() {
        let path = config.database.clone();
        Some(
            acq_rt
                .spawn(async move { Store::open_with_connections(&path, 2).await })
                .await
                .context("the acquisition store task failed")?
                .with_context(|| format!("database = {}", config.database.display()))?,
        )
    } else {
        None
    };
    let engine: Option<Arc<EngineHandle>> =
        device.clone().zip(engine_store).map(|(dev, engine_store)| {
            let cfg = EngineConfig {
                operator: std::env::var("USER").ok(),
                clock_factor: goniod::acquisition::duration::clock_factor(&config.device),
                ..EngineConfig::default()
            };
            let _in_acquisition = acq_rt.enter();
            Arc::new(Engine::new(engine_store, dev, cfg).spawn(Mode::Forever))
        });

    let (stop_tx, stop_rx) = watch::channel(false);
    let loader: Loader = Arc::new(|store: Store, ids: Vec<i64>| {
        Box::pin(async move { jobs::data::load_sets(&store, &ids).await })
    });
    let runner = Arc::new(FitRunner {
        config_hash: Some(config.provenance_hash()),
    });
    let workers = jobs::spawn_workers(
        queue.clone(),
        runner,
        loader,
        events.clone(),
        WorkerConfig {
            workers: config.jobs.workers,
            lease_s: config.jobs.lease_s,
            ..WorkerConfig::default()
        },
        stop_rx,
    );

    let listener = tokio::net::TcpListener::bind(config.listen)
        .await
        .with_context(|| format!("cannot listen on {} (key `listen`)", config.listen))?;
    let addr = listener.local_addr()?;
    let state = AppState {
        config: Arc::new(config),
        events,
        started: Instant::now(),
        store: store.clone(),
        queue,
        device: device.clone(),
        device_error,
        engine_progress: engine.as_ref().map(|e| e.progress()),
        engine: engine.clone(),
        instrument,
        wake_workers: workers.wake.clone(),
    };
    if let Some(rx) = state.engine_progress.clone() {
        bridge_progress(state.clone(), rx);
    }
    if let Some(dev) = device.clone() {
        bridge_device(state.clone(), dev);
    }
    let app = api::router(state);
    // Tests and scripts read this exact line to find a port chosen by the OS.
    println!("listening on http://{addr}");
    tracing::info!("listening on http://{addr}");
    axum::serve(listener, app)
        .with_graceful_shutdown(shutdown_signal())
        .await
        .context("server failed")?;

    // Jobs go back to the queue; the engine leaves at its next checkpoint.
    let _ = stop_tx.send(true);
    for h in workers.handles {
        let _ = tokio::time::timeout(Duration::from_secs(10), h).await;
    }
    if let Some(e) = engine {
        match Arc::try_unwrap(e) {
            Ok(handle) => {
                match tokio::time::timeout(Duration::from_secs(120), handle.shutdown()).await {
                    Ok(Ok(())) => tracing::info!("run engine stopped at a checkpoint"),
                    Ok(Err(err)) => tracing::warn!(error = %err, "run engine ended with an error"),
                    Err(_) => tracing::warn!("run engine did not stop within 120 s"),
                }
            }
            Err(shared) => {
                let _ = shared
                    .send(goniod::acquisition::engine::Command::Shutdown)
                    .await;
                tokio::time::sleep(Duration::from_secs(2)).await;
            }
        }
    }
    drop(sim);
    drop(acq);
    if tokio::time::timeout(Duration::from_secs(5), store.close())
        .await
        .is_err()
    {
        tracing::warn!("database connections still busy after 5 s; closing anyway");
    }
    tracing::info!("stopped");
    Ok(())
}
