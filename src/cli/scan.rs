//! `goniod scan`: submit and run scans from the command line against a device.
//!
//! `scan run PLAN --material NAME` queues the plan and runs the engine until the queue is
//! empty. Started again after a crash (`scan resume`, or any `scan run`), the engine first
//! resumes whatever the dead process left running, from its last checkpoint.
//!
//! One process measures into a database at a time (`store::owner`). When a daemon owns the
//! default database, `scan run` without `--database` hands the plan to that daemon through its
//! API and follows the scan there (`--via URL` names a daemon explicitly); with `--database`
//! naming an owned file it is refused, naming the owner. A scan that ends `aborted` or
//! `failed` makes the command exit non-zero.

use anyhow::{bail, Context, Result};
use goniod::acquisition::connect::{connect_serial, sim_next_to, SimProcess};
use goniod::acquisition::engine::{
    continue_scan, force_stop, submit, Engine, EngineConfig, Mode, Submission,
};
use goniod::acquisition::kinematics::InstrumentModel;
use goniod::acquisition::plan::{PlanFormat, ScanPlan};
use goniod::device::Goniometer;
use goniod::store::owner::{current_owner, Owner, OwnerLock};
use goniod::store::{Store, DEFAULT_DB};
use goniod::text::{check_name, check_note, escape_controls};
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
    /// SQLite database (created with its directory if missing) [default: data/goniod.db].
    #[arg(long)]
    pub database: Option<PathBuf>,
}

impl DbArgs {
    fn path(&self) -> PathBuf {
        self.database
            .clone()
            .unwrap_or_else(|| PathBuf::from(DEFAULT_DB))
    }
}

/// Takes the database's owner lock for this command, or says who holds it.
fn own(db: &std::path::Path) -> Result<OwnerLock> {
    OwnerLock::acquire(
        db,
        &Owner {
            pid: std::process::id(),
            role: "cli".into(),
            address: None,
        },
    )
    .map_err(|e| {
        let hint = match &e {
            goniod::store::owner::OwnerError::Owned { owner, .. } if owner.address.is_some() => {
                " (give --via URL, or no --database, to hand the plan to that daemon)"
            }
            _ => "",
        };
        anyhow::anyhow!("{e}{hint}")
    })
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
    /// Baud rate of the serial line [default: `[device] baud` of the configuration, 921600].
    #[arg(long)]
    pub baud: Option<u32>,
    /// Start a `gonio-sim` (next to this binary) on a pty and use it as the device; it simulates
    /// the configuration's `[device]` material, seed and speed (as `goniod serve` does) unless
    /// `--sim-arg` says otherwise.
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
    /// Material name the scan belongs to [default with `--sim`: the material simulated,
    /// `[device] material` of the configuration (frosted-glass) unless
    /// `--sim-arg=--material=NAME` says otherwise; required otherwise].
    #[arg(long)]
    pub material: Option<String>,
    /// A seed recorded with the scan (e.g. the simulator's).
    #[arg(long)]
    pub seed: Option<i64>,
    /// Hand the plan to the daemon at this address (e.g. `http://127.0.0.1:8080`) and follow
    /// the scan there. Without it, and without `--database`, a daemon that owns the default
    /// database is used when one runs.
    #[arg(long, conflicts_with_all = ["database", "device", "sim"])]
    pub via: Option<String>,
    /// The daemon's API token (for `--via`); default: the `GONIOD_API__TOKEN` variable.
    #[arg(long)]
    pub token: Option<String>,
    #[command(flatten)]
    pub device: DeviceArgs,
}

pub fn run(args: Args) -> Result<()> {
    let rt = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    rt.block_on(async move {
        match args.command {
            ScanCommand::Run(a) => run_plan(a).await,
            ScanCommand::Resume(a) => {
                let _owner = own(&a.db.path())?;
                let store = Store::open(&a.db.path()).await?;
                run_queue(&store, &a).await
            }
            ScanCommand::Continue(a) => {
                let store = Store::open(&a.db.path()).await?;
                continue_scan(&store, a.scan).await?;
                println!("scan {} queued to continue", a.scan);
                Ok(())
            }
            ScanCommand::Abort(a) => {
                check_note("--reason", &a.reason)?;
                let store = Store::open(&a.db.path()).await?;
                let to = force_stop(&store, a.scan, &a.reason).await?;
                println!("scan {} {to}", a.scan);
                Ok(())
            }
            ScanCommand::List(a) => {
                let store = Store::open(&a.path()).await?;
                for s in store.scans().await? {
                    println!(
                        "{:>5}  {:<10} {:<24} {:>10}/{:<10} {}",
                        s.id,
                        s.state,
                        escape_controls(&s.material),
                        s.done_samples,
                        s.total_samples,
                        escape_controls(&s.state_reason.unwrap_or_default())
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
            let config = goniod::config::Config::load(None)?;
            let args = sim_args(&a.sim_args, &config.device);
            let sim = SimProcess::spawn(&sim_next_to(&exe), &args)?;
            (sim.pty.clone(), Some(sim))
        }
        (None, false) => bail!("give --device PATH or --sim"),
    };
    let baud = match a.baud {
        Some(b) => b,
        None => goniod::config::Config::load(None)?.device.baud,
    };
    let driver = connect_serial(&path, baud).await?;
    Ok((Arc::new(driver), sim))
}

/// The material a run is recorded under: `--material`, or with `--sim` the simulator's own.
fn material_of(a: &RunArgs) -> Result<String> {
    if let Some(m) = &a.material {
        return Ok(m.clone());
    }
    if !a.device.sim {
        bail!("give --material NAME: the sample this scan measures (only --sim has a default)");
    }
    let config = goniod::config::Config::load(None)?;
    let args = sim_args(&a.device.sim_args, &config.device);
    Ok(sim_arg(&args, "--material").unwrap_or(config.device.material))
}

/// The value of `--NAME VALUE` or `--NAME=VALUE` in a simulator command line.
fn sim_arg(args: &[String], name: &str) -> Option<String> {
    let mut found = None;
    let mut it = args.iter();
    while let Some(x) = it.next() {
        if let Some(v) = x.strip_prefix(name).and_then(|r| r.strip_prefix('=')) {
            found = Some(v.to_string());
        } else if x == name {
            found = it.next().cloned();
        }
    }
    found
}

/// The simulator's command line for `--sim`: the `[device]` material, seed and clock speed of
/// the configuration (as `goniod serve` starts it; `GONIOD_DEVICE__SPEED=20` applies), each
/// unless a `--sim-arg` sets it, then the `--sim-arg`s.
fn sim_args(extra: &[String], d: &goniod::config::DeviceConfig) -> Vec<String> {
    let mut args = Vec::new();
    for (name, value) in [
        ("--material", d.material.clone()),
        ("--seed", d.seed.to_string()),
        ("--speed", d.speed.to_string()),
    ] {
        if sim_arg(extra, name).is_none() {
            args.push(format!("{name}={value}"));
        }
    }
    args.extend(extra.iter().cloned());
    args
}

async fn run_plan(mut a: RunArgs) -> Result<()> {
    let material = material_of(&a)?;
    check_name("--material", &material)?;
    a.material = Some(material.clone());
    if let Some(o) = &a.device.operator {
        check_name("--operator", o)?;
    }
    let text = std::fs::read_to_string(&a.plan)
        .with_context(|| format!("cannot read plan {}", a.plan.display()))?;
    let name = a.plan.display().to_string();
    let plan = ScanPlan::parse(&text, PlanFormat::detect(&name, &text), &name)?;
    let daemon = match &a.via {
        Some(url) => Some(url.clone()),
        None if a.device.db.database.is_none() => current_owner(&a.device.db.path())
            .filter(|o| o.role == "daemon")
            .and_then(|o| {
                let url = o.address.clone()?;
                eprintln!(
                    "{o} owns {}: handing the plan to it",
                    a.device.db.path().display()
                );
                Some(url)
            }),
        None => None,
    };
    if let Some(url) = daemon {
        let token = a
            .token
            .clone()
            .or_else(|| std::env::var("GONIOD_API__TOKEN").ok())
            .filter(|t| !t.is_empty());
        return via_daemon(&url, token.as_deref(), &plan, &a).await;
    }
    let _owner = own(&a.device.db.path())?;
    let store = Store::open(&a.device.db.path()).await?;
    let (dev, sim) = open_device(&a.device).await?;
    let model = InstrumentModel::of_device(dev.as_ref());
    let id = submit(
        &store,
        &plan,
        &model,
        &Submission {
            material,
            operator: a.device.operator.clone(),
            config_hash: None,
            seed: a.seed,
            instrument: None,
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
    if let Some(o) = &a.operator {
        check_name("--operator", o)?;
    }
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
        let bar = super::progress::Progress::count("scan", 0, "samples");
        while progress.changed().await.is_ok() {
            let p = progress.borrow().clone();
            if let Some(p) = p {
                bar.set_count(p.done, p.total, &format!("scan {} {}", p.scan, p.state));
            }
        }
    });
    let r = handle.join().await;
    printer.abort();
    Ok(r?)
}

async fn report(store: &Store, id: i64) -> Result<()> {
    let s = store.scan(id).await?;
    finish(
        id,
        &s.state,
        s.done_samples,
        s.total_samples,
        s.state_reason.as_deref(),
    )
}

/// Prints how a scan ended; an aborted or failed scan is an error (non-zero exit).
fn finish(id: i64, state: &str, done: u64, total: u64, reason: Option<&str>) -> Result<()> {
    let reason = reason
        .map(|r| format!(" ({})", escape_controls(r)))
        .unwrap_or_default();
    let line = format!("scan {id} {state}: {done}/{total} samples{reason}");
    if state == "aborted" || state == "failed" {
        bail!("{line}");
    }
    println!("{line}");
    Ok(())
}

/// Submits `plan` to the daemon at `url` and follows the scan until it is over (or waits for
/// the operator), printing progress as the local engine does.
async fn via_daemon(url: &str, token: Option<&str>, plan: &ScanPlan, a: &RunArgs) -> Result<()> {
    let base = url.trim_end_matches('/').trim_end_matches("/api");
    let client = reqwest::Client::builder()
        .timeout(Duration::from_secs(30))
        .build()
        .context("cannot build the HTTP client")?;
    let body = serde_json::json!({
        "material": a.material,
        "plan": plan,
        "operator": a.device.operator,
    });
    let mut req = client
        .post(format!("{base}/api/scans"))
        .header(reqwest::header::CONTENT_TYPE, "application/json")
        .body(body.to_string());
    if let Some(t) = token {
        req = req.bearer_auth(t);
    }
    let resp = req
        .send()
        .await
        .with_context(|| format!("no goniod daemon answers at {base}"))?;
    let status = resp.status();
    let v: serde_json::Value = resp.json().await.unwrap_or(serde_json::Value::Null);
    if !status.is_success() {
        bail!(
            "{base}: the daemon refused the scan ({status}): {}",
            v["message"].as_str().unwrap_or("")
        );
    }
    let Some(id) = v["id"].as_i64() else {
        bail!("{base}: the daemon's answer has no scan id: {v}");
    };
    println!("scan {id} queued at {base}");
    let bar = super::progress::Progress::count("scan", 0, "samples");
    loop {
        let s: serde_json::Value = client
            .get(format!("{base}/api/scans/{id}"))
            .send()
            .await
            .with_context(|| format!("{base}: lost the daemon while following scan {id}"))?
            .json()
            .await
            .with_context(|| format!("{base}: scan {id}: the answer is not JSON"))?;
        let state = s["state"].as_str().unwrap_or("?").to_string();
        let (done, total) = (
            s["progress"]["done"].as_u64().unwrap_or(0),
            s["progress"]["total"].as_u64().unwrap_or(0),
        );
        bar.set_count(done, total, &format!("scan {id} {state}"));
        let reason = s["state_reason"].as_str();
        match state.as_str() {
            "done" | "aborted" | "failed" => return finish(id, &state, done, total, reason),
            "paused" if reason.is_some_and(|r| r.starts_with("awaiting operator")) => {
                bail!(
                    "scan {id} waits for the operator at {base}: {}",
                    reason.unwrap_or("")
                )
            }
            _ => tokio::time::sleep(Duration::from_millis(500)).await,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{sim_arg, sim_args};

    #[test]
    fn the_simulator_gets_the_configured_device_unless_told_otherwise() {
        let d = goniod::config::Config::load_with_env(None, figment_free_env())
            .unwrap()
            .device;
        let args = sim_args(&[], &d);
        assert_eq!(
            sim_arg(&args, "--material").as_deref(),
            Some("frosted-glass")
        );
        assert_eq!(sim_arg(&args, "--speed").as_deref(), Some("1"));
        let given = [
            "--speed=100".to_string(),
            "--material".into(),
            "mirror".into(),
        ];
        let args = sim_args(&given, &d);
        assert_eq!(sim_arg(&args, "--material").as_deref(), Some("mirror"));
        assert_eq!(sim_arg(&args, "--speed").as_deref(), Some("100"));
        assert_eq!(args.iter().filter(|a| a.starts_with("--speed")).count(), 1);
        assert_eq!(sim_arg(&args, "--seed").as_deref(), Some("1"));
    }

    /// An environment provider that reads nothing, so the test sees the compiled-in defaults.
    fn figment_free_env() -> figment::providers::Env {
        figment::providers::Env::prefixed("GONIOD_TEST_NOTHING_")
    }
}
