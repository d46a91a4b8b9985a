//! `goniod bench api`: the daemon under load. Does acquisition keep its rate while fit jobs
//! run and 200 clients read scan status?
//!
//! # Method
//! Each condition (quiet; fit jobs; readers; fit jobs + readers) gets a fresh `goniod serve`
//! (simulated pgII, its own temporary database) that measures the *same* scan from its start:
//! same plan, same seed, so segment k is the same detector path in every run. The database
//! stamps every committed segment (`segments.committed_at`, SQLite's clock, 1 ms), so each
//! segment's duration is the time between its commit and the previous one: a per-segment
//! rate, not a rate quantised by progress polling. A condition is compared with the quiet run
//! segment by segment (a paired comparison, so segments of different lengths do not bias the
//! ratio): ratio = Σ dt_quiet / Σ dt_loaded over the segments both runs committed inside their
//! windows, with a 95% bootstrap band over segments.
//!
//! The fit load is real: before the daemon starts, a synthetic scan (a few 10^5 samples) is
//! imported into its database, and `--fits` Walter jobs on it are queued and running before
//! the measured scan starts. The readers are `--readers` threads of this process, one
//! `GET /api/scans/{id}` at a time each (`Connection: close`). Two things on these two cores
//! would not compete with a real installation, and the benchmark can take them out of the
//! contest explicitly: the load generator itself (`--client-nice`, default 19; clients would
//! sit on other machines) and the simulator process, which stands in for the instrument's
//! own controller (`--sim-nice`, e.g. -5, needs privileges). The CPU each of them used in the
//! window is reported, so the effect of each is visible.
//!
//! It starts its own daemons on loopback ports and stops them; the load is bounded in count
//! and time and stays on loopback.

use anyhow::{bail, Context, Result};
use goniod::formats::pabopto::{self, WriteFormat, WriteHeader};
use goniod::store::Store;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Arguments of `goniod bench api`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Concurrent readers.
    #[arg(long, default_value_t = 200)]
    pub readers: usize,
    /// Seconds of each measured window.
    #[arg(long, default_value_t = 12.0)]
    pub seconds: f64,
    /// Simulated clock factor of the daemon's device.
    #[arg(long, default_value_t = 20.0)]
    pub speed: f64,
    /// Walter fit jobs queued during the loaded conditions; the daemon's 2 workers run two at
    /// a time, so more than 2 keep fits running through the whole window.
    #[arg(long, default_value_t = 6)]
    pub fits: usize,
    /// Samples of the imported scan the fits work on.
    #[arg(long, default_value_t = 300_000)]
    pub fit_samples: usize,
    /// Nice value of the reader threads (19: the load generator yields to the daemon, as
    /// clients on other machines would; 0: it competes).
    #[arg(long, default_value_t = 19, allow_negative_numbers = true)]
    pub client_nice: i32,
    /// Nice value given to the simulator process (0: leave it; negative needs privileges).
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    pub sim_nice: i32,
    /// Conditions to run, comma-separated, from quiet, fit, readers, fit+readers; the first
    /// must be quiet (the reference).
    #[arg(long, default_value = "quiet,fit,readers,fit+readers")]
    pub conditions: String,
    /// Bootstrap resamples of the confidence band.
    #[arg(long, default_value_t = 2000)]
    pub bootstrap: usize,
}

fn request(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: Option<&str>,
) -> Result<(u16, String)> {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(5))?;
    s.set_read_timeout(Some(Duration::from_secs(30)))?;
    let body = body.unwrap_or("");
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )?;
    let mut raw = String::new();
    s.read_to_string(&mut raw)?;
    let status = raw
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = raw
        .split_once("\r\n\r\n")
        .map(|x| x.1.to_string())
        .unwrap_or_default();
    Ok((status, body))
}

fn get_json(addr: SocketAddr, path: &str) -> Result<serde_json::Value> {
    let (st, b) = request(addr, "GET", path, None)?;
    if st != 200 {
        bail!("GET {path}: HTTP {st} {b}");
    }
    serde_json::from_str(&b).with_context(|| format!("GET {path}: not JSON"))
}

fn post_id(addr: SocketAddr, path: &str, body: &str) -> Result<i64> {
    let (st, b) = request(addr, "POST", path, Some(body))?;
    if st != 201 {
        bail!("POST {path}: HTTP {st} {b}");
    }
    let v: serde_json::Value = serde_json::from_str(&b)?;
    v["id"].as_i64().context("no id in the reply")
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn epoch_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Sets the calling thread's nice value (Linux; per thread).
fn nice_this_thread(n: i32) {
    #[cfg(target_os = "linux")]
    // SAFETY: gettid and setpriority have no memory-safety preconditions; failure is harmless.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        let _ = libc::setpriority(libc::PRIO_PROCESS, tid, n);
    }
}

/// Sets the nice value of every thread of process `pid`; false if any failed.
fn nice_process(pid: u32, n: i32) -> bool {
    let mut ok = true;
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task"))
        .map(|d| d.flatten().collect::<Vec<_>>())
        .unwrap_or_default();
    for t in tasks {
        let Some(tid) = t.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        #[cfg(target_os = "linux")]
        // SAFETY: setpriority has no memory-safety preconditions.
        unsafe {
            ok &= libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, n) == 0;
        }
        #[cfg(not(target_os = "linux"))]
        {
            let _ = tid;
            ok = false;
        }
    }
    ok
}

/// CPU seconds (user + system) a process has used, from `/proc/PID/stat`.
fn cpu_seconds(pid: u32) -> Option<f64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = s.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some(ticks / if hz > 0.0 { hz } else { 100.0 })
}

/// The `gonio-sim` child of the daemon.
pub(super) fn simulator_pid(daemon: u32) -> Option<u32> {
    let tasks = std::fs::read_dir(format!("/proc/{daemon}/task")).ok()?;
    for t in tasks.flatten() {
        let children = std::fs::read_to_string(t.path().join("children")).unwrap_or_default();
        for c in children
            .split_whitespace()
            .filter_map(|c| c.parse::<u32>().ok())
        {
            let comm = std::fs::read_to_string(format!("/proc/{c}/comm")).unwrap_or_default();
            if comm.trim() == "gonio-sim" {
                return Some(c);
            }
        }
    }
    None
}

/// One measured condition.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Condition {
    Quiet,
    Fit,
    Readers,
    FitReaders,
}

impl Condition {
    fn parse(s: &str) -> Result<Condition> {
        Ok(match s.trim() {
            "quiet" => Condition::Quiet,
            "fit" => Condition::Fit,
            "readers" => Condition::Readers,
            "fit+readers" => Condition::FitReaders,
            other => bail!(
                "--conditions: unknown condition `{other}` (quiet, fit, readers, fit+readers)"
            ),
        })
    }
    fn fits(self) -> bool {
        matches!(self, Condition::Fit | Condition::FitReaders)
    }
    fn readers(self) -> bool {
        matches!(self, Condition::Readers | Condition::FitReaders)
    }
    fn label(self, a: &Args) -> String {
        match self {
            Condition::Quiet => "quiet".into(),
            Condition::Fit => format!("{} fit jobs", a.fits),
            Condition::Readers => format!("{} readers", a.readers),
            Condition::FitReaders => format!("{} fit jobs + {} readers", a.fits, a.readers),
        }
    }
}

/// What one condition measured.
struct Measured {
    condition: Condition,
    /// seg_index -> (samples, seconds since the previous commit), for segments whose previous
    /// and own commits fall inside the window.
    segments: Vec<(i64, i64, f64)>,
    latencies_ms: Vec<f64>,
    errors: usize,
    window_s: f64,
    sim_cpu: Option<f64>,
    daemon_cpu: Option<f64>,
    client_cpu: Option<f64>,
    jobs_running_start: usize,
    jobs_running_end: usize,
    sim_reniced: Option<bool>,
}

/// The scan the daemon measures: many incidences, both hemispheres, ring paths.
const PLAN: &str = r#"{"material": "bench", "plan": {"incident": {"theta": [0, 15, 30, 45, 60, 75], "phi": [0, 90]},
    "hemispheres": ["reflection", "transmission"], "path_spacing_deg": 3.0, "step_deg": 0.2, "peak": null}}"#;

/// Writes the fits' data set as pab-opto files (once) and returns their paths.
fn fit_files(dir: &Path, samples: usize) -> Result<Vec<PathBuf>> {
    let s = super::bench_walter::scan_of_size(samples, 7);
    let mut files = Vec::new();
    for (k, set) in s.sets.iter().enumerate() {
        let p = dir.join(format!("fitdata-{k}.txt"));
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(&p).with_context(|| format!("cannot create {}", p.display()))?,
        );
        let h = WriteHeader {
            sample_name: Some("bench api fit data".into()),
            format: WriteFormat::Bsdf,
        };
        pabopto::write(set, &h, &mut f)?;
        f.flush()?;
        files.push(p);
    }
    Ok(files)
}

pub(super) struct DaemonProcess {
    pub(super) child: Child,
    pub(super) addr: SocketAddr,
}

impl Drop for DaemonProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start_daemon(dir: &Path, speed: f64) -> Result<DaemonProcess> {
    start_daemon_with(dir, speed, &[])
}

/// A `goniod serve` in `dir` on a port the OS picks, with extra environment variables.
pub(super) fn start_daemon_with(
    dir: &Path,
    speed: f64,
    env: &[(&str, &str)],
) -> Result<DaemonProcess> {
    let exe = std::env::current_exe()?;
    let mut child = Command::new(&exe)
        .arg("serve")
        .current_dir(dir)
        .env("GONIOD_LISTEN", "127.0.0.1:0")
        .env("GONIOD_DEVICE__SPEED", speed.to_string())
        .env("RUST_LOG", "warn")
        .envs(env.iter().copied())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        // A rebuilt binary leaves `current_exe` pointing at a deleted file: say which.
        .with_context(|| format!("cannot start the daemon {}", exe.display()))?;
    let out = child.stdout.take().context("daemon stdout")?;
    let mut line = String::new();
    BufReader::new(out).read_line(&mut line)?;
    let addr: SocketAddr = match line
        .trim()
        .strip_prefix("listening on http://")
        .map(str::parse)
    {
        Some(Ok(a)) => a,
        _ => {
            let _ = child.kill();
            let _ = child.wait();
            bail!("the daemon did not report its address: {line:?}");
        }
    };
    Ok(DaemonProcess { child, addr })
}

fn wait_for(what: &str, secs: f64, mut ok: impl FnMut() -> Result<bool>) -> Result<()> {
    let t = Instant::now();
    while !ok()? {
        if t.elapsed().as_secs_f64() > secs {
            bail!("{what} within {secs} s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}

fn jobs_running(addr: SocketAddr) -> Result<usize> {
    let v = get_json(addr, "/api/jobs")?;
    Ok(v.as_array()
        .map(|a| a.iter().filter(|j| j["state"] == "running").count())
        .unwrap_or(0))
}

/// Runs one condition in a fresh daemon.
fn measure(
    c: Condition,
    a: &Args,
    files: &[PathBuf],
    rt: &tokio::runtime::Runtime,
) -> Result<Measured> {
    let dir = tempfile::tempdir()?;
    let db = dir.path().join("data").join("goniod.db");
    // The fits' data set is scan 1; the measured scan is scan 2, in every condition alike.
    rt.block_on(async {
        let store = Store::open(&db).await?;
        goniod::store::pabopto_io::import(
            &store,
            files,
            "fit data",
            &goniod::store::pabopto_io::ImportOptions::default(),
        )
        .await?;
        store.close().await;
        anyhow::Ok(())
    })?;
    let d = start_daemon(dir.path(), a.speed)?;
    let addr = d.addr;
    let sim = simulator_pid(d.child.id());
    let sim_reniced = match (sim, a.sim_nice) {
        (_, 0) => None,
        (Some(pid), n) => Some(nice_process(pid, n)),
        (None, _) => Some(false),
    };
    if c.fits() {
        for _ in 0..a.fits {
            post_id(
                addr,
                "/api/jobs",
                r#"{"scan": 1, "kind": "walter", "options": {"restarts": 32, "ttree-res": 7}}"#,
            )?;
        }
        wait_for("no fit job started", 60.0, || {
            Ok(jobs_running(addr)? >= a.fits.min(2))
        })?;
    }
    let scan = post_id(addr, "/api/scans", PLAN)?;
    let path = format!("/api/scans/{scan}");
    let n_readers = if c.readers() { a.readers } else { 0 };
    let readers = Readers::start(n_readers, addr, &path, a.client_nice);
    let pids = (sim, d.child.id(), std::process::id());
    let result = window(addr, &path, c.fits(), pids, a.seconds);
    let (latencies_ms, errors) = readers.stop();
    drop(d);
    let w = result?;
    let rows: Vec<(i64, i64, f64)> = rt.block_on(async {
        let store = Store::open(&db).await?;
        let rows = store.segment_commit_times(scan).await?;
        store.close().await;
        anyhow::Ok(rows)
    })?;
    let (t0, t1) = (w.t0, w.t1);
    let segments = rows
        .windows(2)
        .filter(|x| x[0].2 >= t0 && x[1].2 <= t1 && x[1].0 == x[0].0 + 1)
        .map(|x| (x[1].0, x[1].1, x[1].2 - x[0].2))
        .collect();
    let delta = |x: Option<f64>, y: Option<f64>| Some((y? - x?) / (t1 - t0));
    Ok(Measured {
        condition: c,
        segments,
        latencies_ms,
        errors,
        window_s: t1 - t0,
        sim_cpu: delta(w.cpu0.0, w.cpu1.0),
        daemon_cpu: delta(w.cpu0.1, w.cpu1.1),
        client_cpu: if c.readers() {
            delta(w.cpu0.2, w.cpu1.2)
        } else {
            None
        },
        jobs_running_start: w.jobs0,
        jobs_running_end: w.jobs1,
        sim_reniced,
    })
}

/// Client threads polling the scan's status as fast as they can, each request timed.
struct Readers {
    stop: Arc<AtomicBool>,
    lat: Arc<Mutex<Vec<f64>>>,
    errors: Arc<Mutex<usize>>,
    handles: Vec<std::thread::JoinHandle<()>>,
}

impl Readers {
    fn start(n: usize, addr: SocketAddr, path: &str, nice: i32) -> Readers {
        let r = Readers {
            stop: Arc::new(AtomicBool::new(false)),
            lat: Arc::new(Mutex::new(Vec::new())),
            errors: Arc::new(Mutex::new(0)),
            handles: Vec::new(),
        };
        let handles = (0..n)
            .map(|_| {
                let (stop, lat, errors, path) = (
                    r.stop.clone(),
                    r.lat.clone(),
                    r.errors.clone(),
                    path.to_string(),
                );
                std::thread::spawn(move || {
                    nice_this_thread(nice);
                    let mut local = Vec::new();
                    let mut errs = 0;
                    while !stop.load(Ordering::Relaxed) {
                        let t = Instant::now();
                        match request(addr, "GET", &path, None) {
                            Ok((200, _)) => local.push(t.elapsed().as_secs_f64() * 1e3),
                            _ => errs += 1,
                        }
                    }
                    lat.lock().unwrap_or_else(|e| e.into_inner()).extend(local);
                    *errors.lock().unwrap_or_else(|e| e.into_inner()) += errs;
                })
            })
            .collect();
        Readers { handles, ..r }
    }

    /// Stops the threads; returns every latency (ms) and the failed requests.
    fn stop(self) -> (Vec<f64>, usize) {
        self.stop.store(true, Ordering::Relaxed);
        for h in self.handles {
            let _ = h.join();
        }
        let lat = std::mem::take(&mut *self.lat.lock().unwrap_or_else(|e| e.into_inner()));
        let errors = *self.errors.lock().unwrap_or_else(|e| e.into_inner());
        (lat, errors)
    }
}

/// CPU seconds of the simulator, the daemon and this process.
type CpuSeconds = (Option<f64>, Option<f64>, Option<f64>);

/// The measurement window: its wall-clock ends, the CPU seconds at each end and the fit jobs
/// running at each end.
struct Window {
    t0: f64,
    t1: f64,
    cpu0: CpuSeconds,
    cpu1: CpuSeconds,
    jobs0: usize,
    jobs1: usize,
}

/// Waits for the scan to run, settles for a second (homing, first moves), then measures a
/// window of `seconds`; the scan must still be running at its end. `pids` are the simulator's
/// (if found), the daemon's and this process's.
fn window(
    addr: SocketAddr,
    path: &str,
    fits: bool,
    pids: (Option<u32>, u32, u32),
    seconds: f64,
) -> Result<Window> {
    let cpu = || {
        (
            pids.0.and_then(cpu_seconds),
            cpu_seconds(pids.1),
            cpu_seconds(pids.2),
        )
    };
    wait_for("the scan did not start", 60.0, || {
        Ok(get_json(addr, path)?["state"] == "running")
    })?;
    std::thread::sleep(Duration::from_secs(1));
    let jobs0 = if fits { jobs_running(addr)? } else { 0 };
    let cpu0 = cpu();
    let t0 = epoch_now();
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let t1 = epoch_now();
    let cpu1 = cpu();
    let jobs1 = if fits { jobs_running(addr)? } else { 0 };
    let state = get_json(addr, path)?["state"].clone();
    if state != "running" {
        bail!("the scan is {state} at the end of the window; use a lower --speed or --seconds");
    }
    Ok(Window {
        t0,
        t1,
        cpu0,
        cpu1,
        jobs0,
        jobs1,
    })
}

/// SplitMix64 for the bootstrap (deterministic).
use goniod::rng::SplitMix64 as Rng;

/// Paired rate ratio of `m` to the reference over the segments both measured: the ratio and
/// its 95% bootstrap band, and the number of segments.
fn paired_ratio(
    reference: &Measured,
    m: &Measured,
    resamples: usize,
) -> Option<(f64, f64, f64, usize)> {
    let pairs: Vec<(f64, f64)> = m
        .segments
        .iter()
        .filter_map(|&(k, n, dt)| {
            reference
                .segments
                .iter()
                .find(|r| r.0 == k && r.1 == n)
                .map(|r| (r.2, dt))
        })
        .collect();
    if pairs.len() < 3 {
        return None;
    }
    let ratio = |idx: &mut dyn Iterator<Item = usize>| {
        let (mut q, mut l) = (0.0, 0.0);
        for i in idx {
            q += pairs[i].0;
            l += pairs[i].1;
        }
        q / l
    };
    let r = ratio(&mut (0..pairs.len()));
    let mut rng = Rng(12345);
    let mut boot: Vec<f64> = (0..resamples.max(10))
        .map(|_| {
            let n = pairs.len();
            let mut idx = (0..n).map(|_| rng.below(n)).collect::<Vec<_>>().into_iter();
            ratio(&mut idx)
        })
        .collect();
    let lo = percentile(&mut boot, 0.025);
    let hi = percentile(&mut boot, 0.975);
    Some((r, lo, hi, pairs.len()))
}

fn fmt_cpu(x: Option<f64>) -> String {
    x.map(|v| format!("{:.0}%", v * 100.0))
        .unwrap_or_else(|| "-".into())
}

pub fn run(a: Args) -> Result<()> {
    let conditions: Vec<Condition> = a
        .conditions
        .split(',')
        .map(Condition::parse)
        .collect::<Result<_>>()?;
    if conditions.first() != Some(&Condition::Quiet) {
        bail!("--conditions must start with quiet (the reference)");
    }
    if a.readers == 0 || a.readers > 1000 {
        bail!("--readers must be 1..=1000 (the load stays bounded)");
    }
    if !(a.seconds > 0.0 && a.seconds <= 600.0) {
        bail!("--seconds must be in (0, 600]");
    }
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let work = tempfile::tempdir()?;
    let files = fit_files(work.path(), a.fit_samples)?;
    let mut results = Vec::new();
    for &c in &conditions {
        eprintln!("measuring: {}", c.label(&a));
        results.push(measure(c, &a, &files, &rt)?);
    }
    println!(
        "speed {} (simulated clock), window {} s, client nice {}, simulator nice {}",
        a.speed, a.seconds, a.client_nice, a.sim_nice
    );
    if let Some(ok) = results.iter().find_map(|m| m.sim_reniced) {
        if !ok {
            println!("note: renicing the simulator failed (needs privileges); it ran at nice 0");
        }
    }
    println!(
        "| condition | segments | samples/s | ratio to quiet (95% band) | status p50 / p99 ms | requests (errors) | CPU: simulator / daemon / load client | fit jobs running (start, end) |"
    );
    println!("|---|---:|---:|---|---|---:|---|---|");
    let reference = &results[0];
    for m in &results {
        let n: i64 = m.segments.iter().map(|s| s.1).sum();
        let t: f64 = m.segments.iter().map(|s| s.2).sum();
        let rate = n as f64 / t;
        let ratio = if m.condition == Condition::Quiet {
            "1 (reference)".to_string()
        } else {
            match paired_ratio(reference, m, a.bootstrap) {
                Some((r, lo, hi, k)) => format!("{r:.3} ({lo:.3}..{hi:.3}, {k} paired)"),
                None => "too few paired segments".into(),
            }
        };
        let mut l = m.latencies_ms.clone();
        let lat = if l.is_empty() {
            "-".into()
        } else {
            format!(
                "{:.1} / {:.1}",
                percentile(&mut l, 0.5),
                percentile(&mut l, 0.99)
            )
        };
        let req = if m.condition.readers() {
            format!("{} ({})", m.latencies_ms.len(), m.errors)
        } else {
            "-".into()
        };
        println!(
            "| {} | {} | {rate:.0} | {ratio} | {lat} | {req} | {} / {} / {} | {} |",
            m.condition.label(&a),
            m.segments.len(),
            fmt_cpu(m.sim_cpu),
            fmt_cpu(m.daemon_cpu),
            fmt_cpu(m.client_cpu),
            if m.condition.fits() {
                format!("{}, {}", m.jobs_running_start, m.jobs_running_end)
            } else {
                "-".into()
            },
        );
        let _ = m.window_s;
    }
    Ok(())
}
