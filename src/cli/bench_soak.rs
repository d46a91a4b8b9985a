//! `goniod bench soak`: the daemon's data safety under the faults of a lab, repeated.
//!
//! One daemon (simulated pgII, its own database in a scratch directory) measures a queue of
//! scans and fits each finished one, while this command, at moments drawn from `--seed`,
//! does one of: `kill -9` of the daemon (restarted at once), `kill -9` of the simulator (the
//! daemon must reconnect by itself), SIGTERM with two event streams open (the daemon must
//! exit within `[api] shutdown_s`), or a second process that tries to measure into the same
//! database (it must be refused). Paused scans are resumed as an operator would. After the
//! last cycle everything is left to finish, and the database is checked: every scan `done`
//! with exactly its planned number of samples and no sample twice, every job `done` with
//! exactly one model. Any violation makes the command fail.

use super::bench_api::{simulator_pid, start_daemon_with, DaemonProcess};
use anyhow::{bail, Context, Result};
use goniod::store::Store;
use serde_json::{json, Value};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Arguments of `goniod bench soak`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Fault cycles.
    #[arg(long, default_value_t = 20)]
    pub cycles: usize,
    /// Seed of the fault schedule.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Simulated clock factor of the daemon's device.
    #[arg(long, default_value_t = 100.0)]
    pub speed: f64,
    /// Scratch directory (kept); default: a temporary one, removed at the end.
    #[arg(long)]
    pub dir: Option<PathBuf>,
}

/// The fault schedule's generator (xorshift64*: reproducible from `--seed`, nothing more).
struct Schedule(u64);

impl Schedule {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
}

#[derive(Default, Debug)]
struct Tally {
    kill_daemon: u32,
    kill_sim: u32,
    sigterm: u32,
    second_owner: u32,
    idle: u32,
    worst_sigterm_s: f64,
}

fn plan() -> Value {
    json!({
        "incident": [{"theta": 20, "phi": 0}, {"theta": 50, "phi": 0}],
        "hemispheres": ["reflection"],
        "path_spacing_deg": 8.0,
        "step_deg": 1.0
    })
}

fn sigterm(pid: u32) {
    // SAFETY: kill(2) has no memory-safety preconditions.
    unsafe {
        libc::kill(pid as libc::pid_t, libc::SIGTERM);
    }
}

fn sigkill(pid: u32) {
    // SAFETY: as above.
    unsafe {
        libc::kill(pid as libc::pid_t, libc::SIGKILL);
    }
}

async fn get(c: &reqwest::Client, base: &str, path: &str) -> Result<Value> {
    Ok(c.get(format!("{base}{path}")).send().await?.json().await?)
}

async fn post(c: &reqwest::Client, base: &str, path: &str, body: Value) -> Result<Value> {
    let r = c
        .post(format!("{base}{path}"))
        .header(reqwest::header::CONTENT_TYPE, "application/json")
        .body(body.to_string())
        .send()
        .await?;
    Ok(r.json().await.unwrap_or(Value::Null))
}

/// Resumes paused scans, submits the next scan when none is unfinished, and queues one fit
/// per finished scan that has none.
async fn operate(
    c: &reqwest::Client,
    base: &str,
    submitted: &mut usize,
    want: usize,
    fitted: &mut Vec<i64>,
) -> Result<()> {
    let scans = get(c, base, "/api/scans").await?;
    let scans = scans.as_array().cloned().unwrap_or_default();
    let mut open = false;
    for s in &scans {
        let id = s["id"].as_i64().unwrap_or(0);
        match s["state"].as_str().unwrap_or("") {
            "paused" => {
                post(c, base, &format!("/api/scans/{id}/resume"), json!({})).await?;
                open = true;
            }
            "done" if !fitted.contains(&id) => {
                post(
                    c,
                    base,
                    "/api/jobs",
                    json!({"scan": id, "kind": "walter", "options": {}}),
                )
                .await?;
                fitted.push(id);
            }
            "done" => {}
            "aborted" | "failed" => bail!("scan {id} ended {}: {}", s["state"], s["state_reason"]),
            _ => open = true,
        }
    }
    if !open && *submitted < want {
        post(
            c,
            base,
            "/api/scans",
            json!({"material": "soak", "plan": plan()}),
        )
        .await?;
        *submitted += 1;
    }
    Ok(())
}

pub fn run(a: Args) -> Result<()> {
    let tmp = tempfile::tempdir().context("cannot make a scratch directory")?;
    let dir = a.dir.clone().unwrap_or_else(|| tmp.path().to_path_buf());
    std::fs::create_dir_all(&dir)?;
    std::fs::write(dir.join("plan.json"), plan().to_string())?;
    let rt = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    // The HTTP client and the streams it opens belong to this runtime.
    let _in_runtime = rt.enter();
    let started = Instant::now();
    let mut sched = Schedule(a.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let mut tally = Tally::default();
    let want = a.cycles.div_ceil(3).max(2);
    let (mut submitted, mut fitted) = (0usize, Vec::new());
    let env = [("GONIOD_ACQUISITION__RESUME", "ask")];
    let mut daemon: Option<DaemonProcess> = None;
    let c = reqwest::Client::builder()
        .timeout(Duration::from_secs(30))
        .build()?;
    let mut bar = super::progress::Progress::count("bench soak", a.cycles as u64, "cycles");
    for cycle in 0..a.cycles {
        bar.set_count(cycle as u64, a.cycles as u64, "");
        let d = match daemon.take() {
            Some(d) => d,
            None => start_daemon_with(&dir, a.speed, &env)?,
        };
        let base = format!("http://{}", d.addr);
        rt.block_on(operate(&c, &base, &mut submitted, want, &mut fitted))
            .with_context(|| format!("cycle {cycle}"))?;
        std::thread::sleep(Duration::from_millis(200 + sched.below(1800)));
        daemon = inject_fault(sched.below(5), cycle, d, &rt, &c, &dir, &mut tally)?;
        bar.note(&format!("cycle {cycle}: {tally:?}"));
        bar.set_count(cycle as u64 + 1, a.cycles as u64, "");
    }
    bar.finish();
    // Let everything finish: resume, submit what is left, wait for the fits.
    let d = match daemon.take() {
        Some(d) => d,
        None => start_daemon_with(&dir, a.speed, &env)?,
    };
    let base = format!("http://{}", d.addr);
    rt.block_on(settle(&c, &base, &mut submitted, want, &mut fitted))?;
    let models = rt.block_on(get(&c, &base, "/api/models"))?;
    let jobs = rt.block_on(get(&c, &base, "/api/jobs"))?;
    drop(d);
    let (samples, done) = rt.block_on(verdict(&dir, &models, &jobs))?;
    println!(
        "soak: {} cycles in {:.0} s, seed {}: {} scans done ({samples} samples, none lost \
         or twice), {done} jobs done with one model each; faults: {} daemon kills, {} \
         simulator kills, {} SIGTERMs (slowest exit {:.1} s), {} second owners refused, {} idle",
        a.cycles,
        started.elapsed().as_secs_f64(),
        a.seed,
        submitted,
        tally.kill_daemon,
        tally.kill_sim,
        tally.sigterm,
        tally.worst_sigterm_s,
        tally.second_owner,
        tally.idle
    );
    Ok(())
}

/// One fault of the schedule (`kind` 0..5): kill the daemon, kill its simulator, stop it with
/// SIGTERM while event streams are open, start a second owner of the database (it must be
/// refused), or nothing. Returns the daemon if it is still running.
fn inject_fault(
    kind: u64,
    cycle: usize,
    d: DaemonProcess,
    rt: &tokio::runtime::Runtime,
    c: &reqwest::Client,
    dir: &std::path::Path,
    tally: &mut Tally,
) -> Result<Option<DaemonProcess>> {
    let base = format!("http://{}", d.addr);
    Ok(match kind {
        0 => {
            tally.kill_daemon += 1;
            drop(d); // SIGKILL
            None
        }
        1 => {
            tally.kill_sim += 1;
            if let Some(pid) = simulator_pid(d.child.id()) {
                sigkill(pid);
            }
            Some(d)
        }
        2 => {
            tally.sigterm += 1;
            let mut d = d;
            let streams: Vec<_> = (0..2)
                .filter_map(|_| rt.block_on(c.get(format!("{base}/api/events")).send()).ok())
                .collect();
            let t = Instant::now();
            sigterm(d.child.id());
            loop {
                if d.child.try_wait()?.is_some() {
                    break;
                }
                if t.elapsed() > Duration::from_secs(30) {
                    bail!("cycle {cycle}: the daemon did not exit within 30 s of SIGTERM");
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            tally.worst_sigterm_s = tally.worst_sigterm_s.max(t.elapsed().as_secs_f64());
            drop(streams);
            None
        }
        3 => {
            tally.second_owner += 1;
            let out = Command::new(std::env::current_exe()?)
                .current_dir(dir)
                .args([
                    "scan",
                    "run",
                    "plan.json",
                    "--sim",
                    "--material",
                    "intruder",
                ])
                .args(["--database", "data/goniod.db"])
                .stdin(Stdio::null())
                .output()?;
            let err = String::from_utf8_lossy(&out.stderr);
            if out.status.success() || !err.contains("in use by") {
                bail!("cycle {cycle}: a second process was let in: {err}");
            }
            Some(d)
        }
        _ => {
            tally.idle += 1;
            Some(d)
        }
    })
}

/// Lets everything finish: the daemon resumes, what is left is submitted, the fits end.
async fn settle(
    c: &reqwest::Client,
    base: &str,
    submitted: &mut usize,
    want: usize,
    fitted: &mut Vec<i64>,
) -> Result<()> {
    let limit = Instant::now() + Duration::from_secs(900);
    loop {
        operate(c, base, submitted, want, fitted).await?;
        let scans = get(c, base, "/api/scans").await?;
        let jobs = get(c, base, "/api/jobs").await?;
        let scans_done = scans
            .as_array()
            .is_some_and(|v| v.iter().all(|s| s["state"] == "done"));
        let jobs_over = jobs.as_array().is_some_and(|v| {
            v.iter()
                .all(|j| j["state"] == "done" || j["state"] == "failed")
        });
        if *submitted >= want && scans_done && jobs_over && fitted.len() >= *submitted {
            return Ok(());
        }
        if Instant::now() > limit {
            bail!("not finished within 900 s: scans {scans} jobs {jobs}");
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// The verdict, from the database itself: every scan done with each planned sample stored
/// once, every job done with one model. Returns the samples stored and the jobs done.
async fn verdict(dir: &std::path::Path, models: &Value, jobs: &Value) -> Result<(u64, usize)> {
    let store = Store::open(dir.join("data/goniod.db")).await?;
    let mut samples = 0u64;
    for s in store.scans().await? {
        if s.state != "done" {
            bail!("scan {} ended {}", s.id, s.state);
        }
        let segs = store.segments(s.id, None).await?;
        let mut keys: Vec<(u32, u32)> = segs
            .iter()
            .flat_map(|g| g.samples.iter().map(move |x| (g.seg_index, x.seq)))
            .collect();
        let n = keys.len() as u64;
        keys.sort_unstable();
        keys.dedup();
        if keys.len() as u64 != n {
            bail!(
                "scan {}: {} samples stored twice",
                s.id,
                n - keys.len() as u64
            );
        }
        if n != s.total_samples {
            bail!(
                "scan {}: {n} samples stored, {} planned",
                s.id,
                s.total_samples
            );
        }
        samples += n;
    }
    let jobs = jobs.as_array().cloned().unwrap_or_default();
    let models = models.as_array().map(|m| m.len()).unwrap_or(0);
    let done = jobs.iter().filter(|j| j["state"] == "done").count();
    if done != jobs.len() || models != done {
        bail!(
            "{} jobs, {done} done, {models} models: not one model per job",
            jobs.len()
        );
    }
    store.close().await;
    Ok((samples, done))
}
