//! `goniod bench api`: the daemon under load. 200 concurrent readers poll a running scan's
//! status while a fit job runs; reports read latency (p50/p99) and the scan's sample rate with
//! and without the load and the fit.
//!
//! It starts its own `goniod serve` (simulated pgII, temporary database) on a loopback port
//! and stops it at the end. The load is bounded in count and time and stays on loopback.

use anyhow::{bail, Context, Result};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Arguments of `goniod bench api`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Concurrent readers.
    #[arg(long, default_value_t = 200)]
    pub readers: usize,
    /// Seconds per measured phase.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Simulated clock factor of the daemon's device.
    #[arg(long, default_value_t = 20.0)]
    pub speed: f64,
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

fn scan_done(addr: SocketAddr) -> Result<(u64, String)> {
    let (_, b) = request(addr, "GET", "/api/scans/1", None)?;
    let v: serde_json::Value = serde_json::from_str(&b).context("scan status")?;
    Ok((
        v["progress"]["done"].as_u64().unwrap_or(0),
        v["state"].as_str().unwrap_or("").to_string(),
    ))
}

/// Samples per second of the running scan over `secs`.
fn sample_rate(addr: SocketAddr, secs: f64) -> Result<f64> {
    let t0 = Instant::now();
    let (d0, _) = scan_done(addr)?;
    std::thread::sleep(Duration::from_secs_f64(secs));
    let (d1, state) = scan_done(addr)?;
    if state != "running" {
        bail!("the scan is {state}, not running; use a lower --speed");
    }
    Ok((d1 - d0) as f64 / t0.elapsed().as_secs_f64())
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * p).round() as usize]
}

pub fn run(a: Args) -> Result<()> {
    let dir = tempfile::tempdir()?;
    let exe = std::env::current_exe()?;
    let mut child = Command::new(&exe)
        .arg("serve")
        .current_dir(dir.path())
        .env("GONIOD_LISTEN", "127.0.0.1:0")
        .env("GONIOD_DEVICE__SPEED", a.speed.to_string())
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()?;
    let out = child.stdout.take().context("daemon stdout")?;
    let mut line = String::new();
    BufReader::new(out).read_line(&mut line)?;
    let addr: SocketAddr = line
        .trim()
        .strip_prefix("listening on http://")
        .context("daemon did not report its address")?
        .parse()?;
    let result = measure(addr, &a);
    let _ = child.kill();
    let _ = child.wait();
    result
}

fn measure(addr: SocketAddr, a: &Args) -> Result<()> {
    // A long scan: many incidences, both hemispheres.
    let plan = r#"{"material": "bench", "plan": {"incident": {"theta": [0, 15, 30, 45, 60, 75], "phi": [0, 90]},
        "hemispheres": ["reflection", "transmission"], "path_spacing_deg": 3.0, "step_deg": 0.2, "peak": null}}"#;
    let (st, b) = request(addr, "POST", "/api/scans", Some(plan))?;
    if st != 201 {
        bail!("creating the scan failed: HTTP {st} {b}");
    }
    // Let it start.
    let t = Instant::now();
    while scan_done(addr)?.1 != "running" {
        if t.elapsed() > Duration::from_secs(30) {
            bail!("the scan did not start");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_secs(2));
    let quiet = sample_rate(addr, a.seconds)?;

    // A fit job on an imported-like data set needs samples: wait for the first block, then fit
    // the running scan's committed segments.
    let (st, b) = request(
        addr,
        "POST",
        "/api/jobs",
        Some(r#"{"scan": 1, "kind": "walter", "options": {"restarts": 32, "ttree-res": 7}}"#),
    )?;
    if st != 201 {
        bail!("creating the job failed: HTTP {st} {b}");
    }
    // Let the fit get going, then measure with the fit alone.
    std::thread::sleep(Duration::from_secs(1));
    let fit_only = sample_rate(addr, a.seconds)?;
    let stop = Arc::new(AtomicBool::new(false));
    let lat = Arc::new(Mutex::new(Vec::<f64>::new()));
    let errors = Arc::new(Mutex::new(0usize));
    let handles: Vec<_> = (0..a.readers)
        .map(|_| {
            let stop = stop.clone();
            let lat = lat.clone();
            let errors = errors.clone();
            std::thread::spawn(move || {
                let mut local = Vec::new();
                while !stop.load(Ordering::Relaxed) {
                    let t = Instant::now();
                    match request(addr, "GET", "/api/scans/1", None) {
                        Ok((200, _)) => local.push(t.elapsed().as_secs_f64() * 1e3),
                        _ => *errors.lock().unwrap_or_else(|e| e.into_inner()) += 1,
                    }
                }
                lat.lock().unwrap_or_else(|e| e.into_inner()).extend(local);
            })
        })
        .collect();
    std::thread::sleep(Duration::from_secs(1));
    let loaded = sample_rate(addr, a.seconds);
    stop.store(true, Ordering::Relaxed);
    for h in handles {
        let _ = h.join();
    }
    let loaded = loaded?;
    let (_, job) = request(addr, "GET", "/api/jobs/1", None)?;
    let job: serde_json::Value = serde_json::from_str(&job).unwrap_or_default();
    let mut l = lat.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let n = l.len();
    let p50 = percentile(&mut l, 0.5);
    let p99 = percentile(&mut l, 0.99);
    let errs = *errors.lock().unwrap_or_else(|e| e.into_inner());
    println!("readers: {}  requests: {n}  errors: {errs}", a.readers);
    println!("status latency under load: p50 {p50:.1} ms  p99 {p99:.1} ms");
    println!(
        "scan sample rate: quiet {quiet:.0}/s  fit job alone {fit_only:.0}/s (ratio {:.2})  {} readers + fit job {loaded:.0}/s (ratio {:.2})",
        fit_only / quiet,
        a.readers,
        loaded / quiet
    );
    println!(
        "fit job during the load phase: state {} progress {}",
        job["state"], job["progress"]
    );
    Ok(())
}
