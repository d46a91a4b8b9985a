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
use goniod::api::{self, AppState};
use goniod::config::{Config, DeviceKind, LogFormat};
use goniod::device::driver::{Driver, DriverConfig};
use goniod::device::supervised::{Availability, Backoff, Connector, Supervised};
use goniod::device::transport::TcpTransport;
use goniod::device::{DetectorInfo, DeviceIdentity, Goniometer, Kinematics};
use goniod::events::{EventHub, EventKind};
use goniod::jobs::fits::FitRunner;
use goniod::jobs::{self, Loader, Queue, WorkerConfig, Workers};
use goniod::store::notify::{Listener, Topic};
use goniod::store::owner::{Owner, OwnerLock};
use goniod::store::{Backend, Locator, Store};
use std::future::IntoFuture;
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

/// Logs to stderr as `[log] format` says; human-readable text is coloured only when stderr is
/// a terminal, so a log file or journal gets no ANSI escape sequences.
fn init_tracing(config: &Config) {
    use std::io::IsTerminal;
    use tracing_subscriber::EnvFilter;
    let (format, deprecated) = config.effective_log_format();
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal());
    let _ = match format {
        LogFormat::Json => builder.json().try_init(),
        LogFormat::Human => builder.try_init(),
    };
    if let Some(warning) = deprecated {
        tracing::warn!("{warning}");
    }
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
    init_tracing(&config);
    goniod::jobs::worker::init_fit_threads();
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
    // The shutdown bound is spent by now: only a moment for tasks that are already ending.
    rt.shutdown_timeout(Duration::from_millis(500));
    result
}

/// One attempt to reach the configured instrument: the device, and the simulator process
/// behind it when simulated (kept alive as long as the link).
async fn open_device(
    config: &Config,
) -> Result<(Arc<dyn Goniometer>, Option<Box<dyn Send + Sync>>)> {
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
            let keep: Box<dyn Send + Sync> = Box::new(sim);
            Ok((Arc::new(driver), Some(keep)))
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

/// What the device wrapper reports before any device has answered: the nominal instrument.
fn nominal_device() -> (DeviceIdentity, Kinematics, DetectorInfo) {
    let m = InstrumentModel::nominal();
    let identity = DeviceIdentity {
        vendor: String::new(),
        model: "not connected".into(),
        serial: String::new(),
        firmware: String::new(),
        protocol: 0,
    };
    let detector = DetectorInfo {
        gains: (0..m.ranges).map(|r| 10f64.powi(-(r as i32) - 6)).collect(),
        full_scale: 1.0e6,
        solid_angle_sr: 1.0e-4,
        responsivity: 1.0,
        rel_noise: 0.0,
        dark_sd: 0.0,
        shadow_deg: m.shadow_deg,
    };
    (identity, m.kinematics, detector)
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

/// Republishes the changes other processes make to the shared database (workers on other
/// hosts, other instruments' daemons) on this daemon's event hub, from PostgreSQL's notices.
/// Nothing to do on SQLite, whose one owner publishes its own changes.
async fn bridge_remote(state: AppState) {
    let listener = match Listener::start(&state.store).await {
        Ok(Some(l)) => l,
        Ok(None) => return,
        Err(e) => {
            tracing::warn!(error = %e, "cannot listen for other processes' changes; /api/events shows this daemon's own");
            return;
        }
    };
    tokio::spawn(async move {
        let mut listener = listener;
        loop {
            let notice = match listener.next().await {
                Ok(n) => n,
                Err(e) => {
                    tracing::warn!(error = %e, "listening for other processes' changes failed; retrying");
                    tokio::time::sleep(Duration::from_secs(1)).await;
                    continue;
                }
            };
            match notice.topic {
                Topic::Job => {
                    if let Ok(Some(v)) = state.queue.get(notice.id).await {
                        state.events.publish(EventKind::Job, &v);
                    }
                }
                Topic::Scan => {
                    if let Ok(rec) = state.store.scan(notice.id).await {
                        let v = api::scans::view(&state, rec).await;
                        state.events.publish(EventKind::Scan, &v);
                    }
                }
            }
        }
    });
}

/// Publishes a `device` event whenever the device reports one, its availability changes, or
/// a scan starts or stops measuring (the view's state follows the engine), so the stream says
/// what `GET /api/device` says.
fn bridge_device(
    state: AppState,
    dev: Arc<dyn Goniometer>,
    mut availability: watch::Receiver<Availability>,
) {
    let mut rx = dev.subscribe();
    let mut progress = state.engine_progress.clone();
    tokio::spawn(async move {
        let mut last: Option<serde_json::Value> = None;
        loop {
            let progress_changed = async {
                match progress.as_mut() {
                    Some(p) => p.changed().await.is_ok(),
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                ev = rx.recv() => match ev {
                    Ok(ev) => tracing::debug!(?ev, "device event"),
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                    Err(_) => return,
                },
                r = availability.changed() => if r.is_err() { return },
                ok = progress_changed => if !ok { progress = None },
            }
            let v = api::device::view(&state).await;
            let json = serde_json::to_value(&v).ok();
            // Progress ticks at every segment: publish only what changed.
            let key = json.as_ref().map(|j| {
                let mut j = j.clone();
                if let Some(o) = j.as_object_mut() {
                    o.remove("positions");
                    o.remove("lamp_a");
                }
                j
            });
            if key != last {
                last = key;
                state.events.publish(EventKind::Device, &v);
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

    /// Acquisition gets a runtime (and OS thread) of its own: the driver's I/O tasks and the
    /// run engine are spawned there, so 200 API readers on the main runtime cannot delay a
    /// sweep.
    fn start() -> Result<AcquisitionRuntime> {
        Ok(AcquisitionRuntime(Some(
            tokio::runtime::Builder::new_multi_thread()
                .worker_threads(1)
                .thread_name("goniod-acquisition")
                .enable_all()
                .build()
                .context("cannot start the acquisition runtime")?,
        )))
    }
}

impl Drop for AcquisitionRuntime {
    fn drop(&mut self) {
        if let Some(rt) = self.0.take() {
            rt.shutdown_background();
        }
    }
}

/// The daemon, assembled in order (database, queue, acquisition runtime, device, engine,
/// workers, API) and taken down in reverse within `[api] shutdown_s`: each part is a named
/// helper; what stays here is the order, which is the daemon's safety argument.
async fn serve(config: Config) -> Result<()> {
    let locator = Locator::from_path(&config.database);
    let shown = locator.display();
    let mut owner = claim_database(&config, &locator)?;
    let store = Store::connect(&locator, 4)
        .await
        .with_context(|| format!("database = {shown}"))?;
    let instrument_lock = store
        .lock_instrument(&config.device.instrument)
        .await
        .inspect_err(|e| tracing::error!(error = %e, "refused"))
        .with_context(|| format!("device.instrument = {:?}", config.device.instrument))?;
    let queue = Queue::new(store.clone());
    let requeued = queue.requeue_expired().await?;
    if requeued > 0 {
        tracing::warn!(
            requeued,
            "jobs whose lease expired while goniod was down are queued again"
        );
    }
    let events = EventHub::default();
    let acq = AcquisitionRuntime::start()?;
    let (supervised, instrument) = start_device(&config, acq.rt()).await;
    let device: Arc<dyn Goniometer> = supervised.clone();
    let engine = start_engine(
        &config,
        &locator,
        acq.rt(),
        device.clone(),
        instrument_lock.state(),
    )
    .await?;

    let (stop_tx, stop_rx) = watch::channel(false);
    let workers = start_workers(&config, queue.clone(), events.clone(), stop_rx);

    let listener = tokio::net::TcpListener::bind(config.listen)
        .await
        .with_context(|| format!("cannot listen on {} (key `listen`)", config.listen))?;
    let addr = listener.local_addr()?;
    if let Some(owner) = owner.as_mut() {
        if let Err(e) = owner.set_address(&format!("http://{addr}")) {
            tracing::warn!(error = %e, "cannot record the daemon's address in the owner file");
        }
    }
    let shutdown_bound = Duration::from_secs_f64(config.api.shutdown_s);
    let state = AppState {
        config: Arc::new(config),
        events: events.clone(),
        started: Instant::now(),
        store: store.clone(),
        queue,
        device: Some(device.clone()),
        device_error: None,
        device_availability: Some(supervised.availability()),
        engine_progress: Some(engine.progress()),
        engine_degraded: Some(engine.degraded()),
        engine: Some(engine.clone()),
        instrument,
        wake_workers: workers.wake.clone(),
    };
    if let Some(rx) = state.engine_progress.clone() {
        bridge_progress(state.clone(), rx);
    }
    bridge_device(state.clone(), device.clone(), supervised.availability());
    bridge_remote(state.clone()).await;
    let app = api::router(state);
    // Tests and scripts read this exact line to find a port chosen by the OS.
    println!("listening on http://{addr}");
    tracing::info!("listening on http://{addr}");

    let server_end = listen_until_signal(listener, app).await?;
    let deadline = tokio::time::Instant::now() + shutdown_bound;
    // Event streams end, so the server's graceful shutdown is not held by open console tabs.
    events.close();
    // The running scan stops at once and keeps its committed segments; jobs go back.
    let _ = engine
        .send(goniod::acquisition::engine::RunCommand::Shutdown)
        .await;
    let _ = stop_tx.send(true);
    wait_stopped(deadline, server_end, &engine, workers).await;
    drop(supervised);
    drop(device);
    drop(engine);
    drop(acq);
    let left = deadline.saturating_duration_since(tokio::time::Instant::now());
    if tokio::time::timeout(left.max(Duration::from_millis(200)), store.close())
        .await
        .is_err()
    {
        tracing::warn!("database connections still busy; closing anyway");
    }
    drop(owner);
    tracing::info!("stopped");
    Ok(())
}

/// Waits, up to `deadline`, for the HTTP server, the run engine and the job workers to stop,
/// and says which did not.
async fn wait_stopped(
    deadline: tokio::time::Instant,
    server_end: impl std::future::Future<Output = ()>,
    engine: &EngineHandle,
    workers: Workers,
) {
    let (server_done, engine_done, workers_done) = tokio::join!(
        tokio::time::timeout_at(deadline, server_end),
        tokio::time::timeout_at(deadline, async {
            while !engine.is_finished() {
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }),
        tokio::time::timeout_at(deadline, futures::future::join_all(workers.handles)),
    );
    if server_done.is_err() {
        tracing::warn!("HTTP connections still open at the shutdown bound; closing them");
    }
    match engine_done {
        Ok(()) => tracing::info!("run engine stopped"),
        Err(_) => tracing::warn!("run engine did not stop within the shutdown bound"),
    }
    if workers_done.is_err() {
        tracing::warn!(
            "job workers did not stop within the shutdown bound; their leases will expire"
        );
    }
}

/// Only one process measures into an SQLite file: refuses to start beside another owner.
/// On PostgreSQL the database is shared, one daemon per instrument (the instrument lock).
fn claim_database(config: &Config, locator: &Locator) -> Result<Option<OwnerLock>> {
    match locator.backend() {
        Backend::Sqlite => Ok(Some(
            OwnerLock::acquire(
                &config.database,
                &Owner {
                    pid: std::process::id(),
                    role: "daemon".into(),
                    address: None,
                },
            )
            .inspect_err(|e| tracing::error!(error = %e, "refused: the database has another owner"))
            .with_context(|| format!("database = {}", locator.display()))?,
        )),
        Backend::Postgres => Ok(None),
    }
}

/// The device, reached (and reached again after a loss) in the background with backoff on
/// the acquisition runtime, and the instrument model plans are costed with.
async fn start_device(
    config: &Config,
    acq_rt: &tokio::runtime::Runtime,
) -> (Arc<Supervised>, InstrumentModel) {
    let dev_config = Arc::new(config.clone());
    let connector: Connector = Arc::new(move || {
        let c = dev_config.clone();
        Box::pin(async move { open_device(&c).await.map_err(|e| format!("{e:#}")) })
    });
    let supervised = {
        let _in_acquisition = acq_rt.enter();
        Supervised::start(connector, nominal_device(), Backoff::default())
    };
    let mut availability = supervised.availability();
    // Give the first attempt its chance, so plans are costed with the device's own model.
    let _ = tokio::time::timeout(
        Duration::from_secs(30),
        availability.wait_for(|a| *a != Availability::Connecting),
    )
    .await;
    // Before any device has answered, plans are costed on the model the configured device
    // would report (the simulator's own for a simulated one).
    let instrument = if *availability.borrow() == Availability::Connected {
        InstrumentModel::of_device(supervised.as_ref())
    } else {
        goniod::acquisition::duration::offline_instrument(&config.device).0
    };
    (supervised, instrument)
}

/// The run engine, on the acquisition runtime, writing through connections of its own: on
/// the shared pool its checkpoint commits queued behind every API reader waiting for one of
/// the pool's connections.
async fn start_engine(
    config: &Config,
    locator: &Locator,
    acq_rt: &tokio::runtime::Runtime,
    device: Arc<dyn Goniometer>,
    lock: watch::Receiver<goniod::store::instrument::LockState>,
) -> Result<Arc<EngineHandle>> {
    let engine_locator = locator.clone();
    let engine_store = acq_rt
        .spawn(async move {
            Store::connect_waiting(&engine_locator, 2, std::time::Duration::from_secs(3)).await
        })
        .await
        .context("the acquisition store task failed")?
        .with_context(|| format!("database = {}", locator.display()))?;
    let cfg = EngineConfig {
        operator: std::env::var("USER").ok(),
        resume: config.acquisition.resume,
        clock_factor: goniod::acquisition::duration::clock_factor(&config.device),
        instrument: Some(config.device.instrument.clone()),
        outage_segments: config.acquisition.outage_segments,
        outage_bytes: (config.acquisition.outage_mib * (1u64 << 20) as f64) as usize,
        ..EngineConfig::default()
    };
    let _in_acquisition = acq_rt.enter();
    Ok(Arc::new(
        Engine::new(engine_store, device, cfg)
            .with_instrument_lock(lock)
            .spawn(Mode::Forever),
    ))
}

/// The daemon's own job workers (none with `[jobs] workers = 0`).
fn start_workers(
    config: &Config,
    queue: Queue,
    events: EventHub,
    stop: watch::Receiver<bool>,
) -> Workers {
    let loader: Loader = Arc::new(|store: Store, ids: Vec<i64>| {
        Box::pin(async move { jobs::data::load_sets(&store, &ids).await })
    });
    let runner = Arc::new(FitRunner {
        config_hash: Some(config.provenance_hash()),
    });
    jobs::spawn_workers(
        queue,
        runner,
        loader,
        events,
        WorkerConfig {
            workers: config.jobs.workers,
            lease_s: config.jobs.lease_s,
            ..WorkerConfig::default()
        },
        stop,
    )
}

/// Serves until the first SIGTERM or Ctrl-C (a second one exits at once); returns the
/// server's graceful end, which the caller bounds.
async fn listen_until_signal(
    listener: tokio::net::TcpListener,
    app: axum::Router,
) -> Result<impl std::future::Future<Output = ()>> {
    let (signalled_tx, mut signalled) = watch::channel(false);
    tokio::spawn(async move {
        shutdown_signal().await;
        let _ = signalled_tx.send(true);
        // A second signal: leave at once. Every commit is atomic, so the data are safe.
        shutdown_signal().await;
        tracing::warn!("second signal: exiting at once");
        std::process::exit(130);
    });
    let graceful = {
        let mut s = signalled.clone();
        async move {
            let _ = s.wait_for(|v| *v).await;
        }
    };
    let server = axum::serve(
        listener,
        app.into_make_service_with_connect_info::<api::guard::ServerAddr>(),
    )
    .with_graceful_shutdown(graceful);
    let mut server = Box::pin(server.into_future());
    tokio::select! {
        r = &mut server => {
            r.context("server failed")?;
            // Ended by itself (after the signal): nothing left to wait for.
            return Ok(futures::future::Either::Left(std::future::ready(())));
        }
        _ = signalled.wait_for(|v| *v) => {}
    }
    Ok(futures::future::Either::Right(async move {
        let _ = server.await;
    }))
}
