//! `goniod bench device`: driver throughput through a real pty against the line's capacity.
//!
//! For each baud rate the simulator paces its output at that rate's byte time (10 bits a
//! byte) and runs its clock fast (`--speed 1000`), so the DAQ always outruns the line and the
//! line is the bottleneck. The driver's delivered samples per second are compared with the
//! line's capacity in sample frames per second (bytes/s over the mean frame length, CRC
//! included), and its CPU time per sample comes from `getrusage(RUSAGE_SELF)`.

use anyhow::{bail, Context, Result};
use goniod::acquisition::connect::SimProcess;
use goniod::device::driver::{Driver, DriverConfig};
use goniod::device::geometry::{DetectorPos, SamplePose};
use goniod::device::goniometer::{Goniometer, SweepEvent, SweepPath, SweepSegment};
use goniod::device::protocol::{encode, Frame, SampleFrame};
use goniod::device::transport::SerialTransport;
use goniod::device::RawSample;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Arguments of `goniod bench device`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Baud rates to pace the line at (0 = unpaced: the pty's own speed).
    #[arg(long, value_delimiter = ',', default_values_t = vec![115_200u32, 921_600])]
    baud: Vec<u32>,
    /// Seconds of streaming per baud rate (at the line's capacity).
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// The gonio-sim binary (default: next to this goniod binary).
    #[arg(long)]
    sim: Option<PathBuf>,
    /// Simulated material.
    #[arg(long, default_value = "frosted-glass")]
    material: String,
    /// Turn off CRC suffixes (shorter lines).
    #[arg(long)]
    no_crc: bool,
    /// Write the figures as the "Device driver" section of this Markdown file.
    #[arg(long)]
    write_docs: Option<PathBuf>,
}

/// One measured row.
struct Row {
    baud: u32,
    samples: u64,
    wall_s: f64,
    mean_line_bytes: f64,
    cpu_s: f64,
}

impl Row {
    fn rate(&self) -> f64 {
        self.samples as f64 / self.wall_s
    }
    /// Sample frames per second the line can carry; `None` when unpaced.
    fn capacity(&self) -> Option<f64> {
        (self.baud > 0).then(|| self.baud as f64 / 10.0 / self.mean_line_bytes)
    }
}

fn cpu_seconds() -> f64 {
    // SAFETY: getrusage only writes the struct we pass; a zeroed rusage is a valid value.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    if rc != 0 {
        return f64::NAN;
    }
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

fn sim_path(args: &Args) -> Result<PathBuf> {
    if let Some(p) = &args.sim {
        return Ok(p.clone());
    }
    let me = std::env::current_exe().context("cannot locate the goniod binary")?;
    let p = me.with_file_name("gonio-sim");
    if !p.exists() {
        bail!(
            "{} not found: build it with `cargo build --release -p gonio-sim` or pass --sim",
            p.display()
        );
    }
    Ok(p)
}

fn spawn_sim(exe: &Path, material: &str, baud: u32) -> Result<(SimProcess, String)> {
    let baud = baud.to_string();
    let sim = SimProcess::spawn(
        exe,
        &["--material", material, "--speed", "1000", "--baud", &baud],
    )?;
    let path = sim.pty.clone();
    Ok((sim, path))
}

/// The sample frame the device sent for `s` (all its fields are recoverable exactly except
/// the microsecond clock, whose digit count is what matters here).
fn frame_len(s: &RawSample, crc: bool) -> usize {
    let f = SampleFrame {
        seq: s.seq,
        segment: s.segment,
        index: s.index,
        time_us: (s.time_s * 1e6).round() as u64,
        det_theta_mdeg: (s.detector.theta * 1000.0).round() as i32,
        det_phi_mdeg: (s.detector.phi * 1000.0).round() as i32,
        centicounts: (s.signal * 100.0).round() as u32,
        range: s.range,
        status: s.status,
    };
    encode(&Frame::Sample(f), crc).len()
}

async fn measure(args: &Args, exe: &Path, baud: u32) -> Result<Row> {
    let (_sim, path) = spawn_sim(exe, &args.material, baud)?;
    let cfg = DriverConfig {
        crc: !args.no_crc,
        ..DriverConfig::default()
    };
    let t = SerialTransport {
        path,
        baud: if baud > 0 { baud } else { 921_600 },
    };
    let d = Driver::connect(Box::new(t), cfg).await?;
    d.home().await?;
    // Enough samples to stream for `seconds` at the line's capacity (~50 bytes a frame).
    let n = if baud > 0 {
        (baud as f64 / 10.0 / 50.0 * args.seconds).max(200.0)
    } else {
        50_000.0
    };
    let rate = 1000.0;
    let len = 170.0;
    let path = SweepPath {
        plan: 1,
        sample: SamplePose {
            theta: 30.0,
            phi: 0.0,
        },
        segments: vec![SweepSegment {
            from: DetectorPos {
                theta: 5.0,
                phi: 180.0,
            },
            to: DetectorPos {
                theta: 5.0 + len,
                phi: 180.0,
            },
            speed_deg_s: len / n * rate,
        }],
        rate_hz: rate,
    };
    let mut stream = d.sweep(path).await?;
    let mut first: Option<(Instant, f64)> = None;
    let mut last = Instant::now();
    let mut count = 0u64;
    let mut bytes = 0usize;
    let mut cpu_end = cpu_seconds();
    let deadline = Duration::from_secs_f64(args.seconds * 10.0 + 60.0);
    let result = tokio::time::timeout(deadline, async {
        while let Some(ev) = stream.next().await {
            match ev? {
                SweepEvent::Sample(s) => {
                    // Time from the first sample, so the run-up move is not counted.
                    if first.is_none() {
                        first = Some((Instant::now(), cpu_seconds()));
                    } else {
                        count += 1;
                        bytes += frame_len(&s, !args.no_crc);
                    }
                    last = Instant::now();
                    cpu_end = cpu_seconds();
                }
                SweepEvent::Gap { count, .. } => bail!("{count} samples lost"),
                SweepEvent::End { .. } => break,
                _ => {}
            }
        }
        Ok(())
    })
    .await;
    match result {
        Ok(r) => r?,
        Err(_) => bail!("sweep did not finish within {deadline:?}"),
    }
    let (t0, cpu0) = first.context("no samples arrived")?;
    Ok(Row {
        baud,
        samples: count,
        wall_s: (last - t0).as_secs_f64(),
        mean_line_bytes: bytes as f64 / count.max(1) as f64,
        cpu_s: cpu_end - cpu0,
    })
}

fn table(rows: &[Row], crc: bool) -> String {
    let mut s = String::new();
    s.push_str(&format!(
        "Driver ↔ `gonio-sim` over a real pty, simulator paced at the baud rate's byte time \
         (10 bits/byte), CRC {}. Capacity = (baud/10) / mean sample-line bytes.\n\n",
        if crc { "on" } else { "off" }
    ));
    s.push_str("| line | samples | mean line (B) | capacity (frames/s) | driver (samples/s) | of capacity | CPU per sample (µs) |\n");
    s.push_str("|---|---|---|---|---|---|---|\n");
    for r in rows {
        let line = if r.baud > 0 {
            format!("{} baud", r.baud)
        } else {
            "unpaced pty".to_string()
        };
        let (cap, frac) = match r.capacity() {
            Some(c) => (format!("{c:.0}"), format!("{:.1} %", 100.0 * r.rate() / c)),
            None => ("-".into(), "-".into()),
        };
        s.push_str(&format!(
            "| {line} | {} | {:.1} | {cap} | {:.0} | {frac} | {:.2} |\n",
            r.samples,
            r.mean_line_bytes,
            r.rate(),
            1e6 * r.cpu_s / r.samples.max(1) as f64
        ));
    }
    s
}

/// Replaces (or appends) the `## Device driver` section, leaving other sections alone.
fn write_section(path: &Path, body: &str) -> Result<()> {
    let old = std::fs::read_to_string(path).unwrap_or_else(|_| "# Benchmarks\n".to_string());
    let head = "## Device driver";
    let section = format!("{head}\n\n{body}\n");
    let new = match old.find(head) {
        Some(start) => {
            let rest = &old[start + head.len()..];
            let end = rest
                .find("\n## ")
                .map(|e| start + head.len() + e + 1)
                .unwrap_or(old.len());
            format!("{}{}{}", &old[..start], section, &old[end..])
        }
        None => {
            let sep = if old.ends_with("\n\n") { "" } else { "\n" };
            format!("{old}{sep}{section}")
        }
    };
    std::fs::write(path, new).with_context(|| format!("cannot write {}", path.display()))
}

pub fn run(args: Args) -> Result<()> {
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        bail!("--seconds must be a positive number, got {}", args.seconds);
    }
    let exe = sim_path(&args)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let mut rows = Vec::new();
    let n = args.baud.len() as u64;
    let mut bar = super::progress::Progress::count("bench device", n, "lines");
    for (k, &baud) in args.baud.iter().enumerate() {
        bar.set_count(k as u64, n, &format!("{baud} baud for {} s", args.seconds));
        let row = rt
            .block_on(measure(&args, &exe, baud))
            .with_context(|| format!("benchmark at {baud} baud"))?;
        rows.push(row);
        bar.set_count(k as u64 + 1, n, "");
    }
    bar.finish();
    let t = table(&rows, !args.no_crc);
    print!("{t}");
    if let Some(p) = &args.write_docs {
        let machine = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|c| {
                c.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split(':').nth(1))
                    .map(|s| s.trim().to_string())
            })
            .unwrap_or_else(|| "unknown CPU".into());
        let cores = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(0);
        let body = format!(
            "{t}\nCommand: `goniod bench device --baud {} --seconds {}{}` (release build), \
             machine: {machine}, {cores} cores. The simulator runs its clock at 1000x so its \
             1 kHz DAQ outruns the line and throttles (back-pressure, `! THROTTLE`). \
             CPU per sample is goniod's whole process (user + system, `getrusage`); on a paced \
             line every sample arrives alone and costs a few thread wake-ups, so the unpaced \
             row shows the driver's marginal cost per sample. Other builds shared the machine \
             during the run.\n",
            args.baud
                .iter()
                .map(|b| b.to_string())
                .collect::<Vec<_>>()
                .join(","),
            args.seconds,
            if args.no_crc { " --no-crc" } else { "" }
        );
        write_section(p, &body)?;
    }
    Ok(())
}
