//! `goniod scan`: submit and run scans from the command line against a device.
//!
//! `scan run PLAN --material NAME` queues the plan and runs the engine until the queue is
//! empty. Started again after a crash (`scan resume`, or any `scan run`), the engine first
//! resumes whatever the dead process left running, from its last checkpoint.

use anyhow::{bail, Context, Result};
use goniod::acquisition::connect::{connect_serial, sim_next_to, SimProcess};
use goniod::acquisition::engine::{
    continue_scan, force_stop, submit, Engine, EngineConfig, Mode, Submission,
};
use goniod::acquisition::kinematics::InstrumentModel;
use goniod::acquisition::plan::{PlanFormat, ScanPlan};
use goniod::device::Goniometer;
use goniod::store::{Store, DEFAULT_DB};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// Arguments of `goniod scan`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub command: ScanCommand,
}

#[derive(clap::Subcommand, Debug)]
pub enum ScanCommand {
    /// Queue a plan and run the queue on a device.
    Run(RunArgs),
    /// Run the queue (resuming interrupted scans first) without adding a plan.
    Resume(DeviceArgs),
    /// Put an aborted or failed scan back in the queue as a new run.
    Continue(ScanIdArgs),
    /// Abort a scan from outside its engine (also the way out of a stuck `pausing` or
    /// `stopping`): the data is kept, the reason recorded, a running engine stops at its next
    /// checkpoint.
    Abort(AbortArgs),
    /// List the scans in the database.
    List(DbArgs),
    /// Print the instrument model (kinematics, ranges) a device reports, as JSON.
    Model(DeviceArgs),
}

#[derive(clap::Args, Debug)]
pub struct DbArgs {
    /// SQLite database (created with its directory if missing).
    #[arg(long, default_value = DEFAULT_DB)]
    pub database: PathBuf,
}

#[derive(clap::Args, Debug)]
pub struct ScanIdArgs {
    pub scan: i64,
    #[command(flatten)]
    pub db: DbArgs,
}

#[derive(clap::Args, Debug)]
pub struct AbortArgs {
    pub scan: i64,
    /// Why (recorded with the scan).
    #[arg(long, default_value = "aborted by operator")]
    pub reason: String,
    #[command(flatten)]
    pub db: DbArgs,
}

#[derive(clap::Args, Debug)]
pub struct DeviceArgs {
    #[command(flatten)]
    pub db: DbArgs,
    /// Serial device of the instrument (or of a running `gonio-sim`'s pty).
    #[arg(long, conflicts_with = "sim")]
    pub device: Option<String>,
    /// Baud rate of the serial line.
    #[arg(long, default_value_t = 115200)]
    pub baud: u32,
    /// Start a `gonio-sim` (next to this binary) on a pty and use it as the device.
    #[arg(long)]
    pub sim: bool,
    /// Extra arguments for the simulator, e.g. `--sim-arg=--speed=100 --sim-arg=--seed=7`.
    #[arg(long = "sim-arg", allow_hyphen_values = true)]
    pub sim_args: Vec<String>,
    /// Operator name recorded with the runs.
    #[arg(long)]
    pub operator: Option<String>,
    /// Lamp-monitor deviation from the reference that suspends a scan (fraction).
    #[arg(long, default_value_t = 0.02)]
    pub lamp_tolerance: f64,
    /// How often a suspended scan probes for recovery, milliseconds.
    #[arg(long, default_value_t = 500)]
    pub suspend_poll_ms: u64,
}

#[derive(clap::Args, Debug)]
pub struct RunArgs {
    /// The plan (TOML or JSON).
    pub plan: PathBuf,
    /// Material name the scan belongs to.
    #[arg(long)]
    pub material: String,
    /// A seed recorded with the scan (e.g. the simulator's).
    #[arg(long)]
    pub seed: Option<i64>,
    #[command(flatten)]
    pub device: DeviceArgs,
}

pub fn run(args: Args) -> Result<()> {
    let rt = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    rt.block_on(async move {
        match args.command {
            ScanCommand::Run(a) => run_plan(a).await,
            ScanCommand::Resume(a) => {
                let store = Store::open(&a.db.database).await?;
                run_queue(&store, &a).await
            }
            ScanCommand::Continue(a) => {
                let store = Store::open(&a.db.database).await?;
                continue_scan(&store, a.scan).await?;
                println!("scan {} queued to continue", a.scan);
                Ok(())
            }
            ScanCommand::Abort(a) => {
                let store = Store::open(&a.db.database).await?;
                let to = force_stop(&store, a.scan, &a.reason).await?;
                println!("scan {} {to}", a.scan);
                Ok(())
            }
            ScanCommand::List(a) => {
                let store = Store::open(&a.database).await?;
                for s in store.scans().await? {
                    println!(
                        "{:>5}  {:<10} {:<24} {:>10}/{:<10} {}",
                        s.id,
                        s.state,
                        s.material,
                        s.done_samples,
                        s.total_samples,
                        s.state_reason.unwrap_or_default()
                    );
                }
                Ok(())
            }
            ScanCommand::Model(a) => {
                let (dev, _sim) = open_device(&a).await?;
                let m = InstrumentModel::of_device(dev.as_ref());
                println!("{}", serde_json::to_string_pretty(&m)?);
                Ok(())
            }
        }
    })
}

async fn open_device(a: &DeviceArgs) -> Result<(Arc<dyn Goniometer>, Option<SimProcess>)> {
    let (path, sim) = match (&a.device, a.sim) {
        (Some(p), _) => (p.clone(), None),
        (None, true) => {
            let exe = std::env::current_exe().context("cannot locate the goniod binary")?;
            let sim = SimProcess::spawn(&sim_next_to(&exe), &a.sim_args)?;
            (sim.pty.clone(), Some(sim))
        }
        (None, false) => bail!("give --device PATH or --sim"),
    };
    let driver = connect_serial(&path, a.baud).await?;
    Ok((Arc::new(driver), sim))
}

async fn run_plan(a: RunArgs) -> Result<()> {
    let text = std::fs::read_to_string(&a.plan)
        .with_context(|| format!("cannot read plan {}", a.plan.display()))?;
    let name = a.plan.display().to_string();
    let plan = ScanPlan::parse(&text, PlanFormat::detect(&name, &text), &name)?;
    let store = Store::open(&a.device.db.database).await?;
    let (dev, sim) = open_device(&a.device).await?;
    let model = InstrumentModel::of_device(dev.as_ref());
    let id = submit(
        &store,
        &plan,
        &model,
        &Submission {
            material: a.material.clone(),
            operator: a.device.operator.clone(),
            config_hash: None,
            seed: a.seed,
        },
    )
    .await?;
    println!("scan {id} queued");
    let r = run_engine(&store, dev, &a.device).await;
    drop(sim);
    r?;
    report(&store, id).await
}

async fn run_queue(store: &Store, a: &DeviceArgs) -> Result<()> {
    let (dev, sim) = open_device(a).await?;
    let r = run_engine(store, dev, a).await;
    drop(sim);
    r
}

async fn run_engine(store: &Store, dev: Arc<dyn Goniometer>, a: &DeviceArgs) -> Result<()> {
    let cfg = EngineConfig {
        lamp_tolerance: a.lamp_tolerance,
        lamp_recover: a.lamp_tolerance / 2.0,
        suspend_poll: Duration::from_millis(a.suspend_poll_ms),
        operator: a.operator.clone(),
        ..EngineConfig::default()
    };
    let engine = Engine::new(store.clone(), dev, cfg);
    let handle = engine.spawn(Mode::UntilIdle);
    let mut progress = handle.progress();
    let printer = tokio::spawn(async move {
        while progress.changed().await.is_ok() {
            let p = progress.borrow().clone();
            if let Some(p) = p {
                eprintln!(
                    "scan {} {} {}/{} samples, eta {:.0} s",
                    p.scan, p.state, p.done, p.total, p.eta_s
                );
            }
        }
    });
    let r = handle.join().await;
    printer.abort();
    Ok(r?)
}

async fn report(store: &Store, id: i64) -> Result<()> {
    let s = store.scan(id).await?;
    println!(
        "scan {id} {}: {}/{} samples{}",
        s.state,
        s.done_samples,
        s.total_samples,
        s.state_reason
            .map(|r| format!(" ({r})"))
            .unwrap_or_default()
    );
    Ok(())
}
