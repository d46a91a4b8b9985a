//! Byte I/O of the simulator: a line reader, a paced line writer, and the pty/TCP endpoints.
//!
//! The writer paces output at the configured baud rate (10 bit times per byte), as a real
//! serial line would, and applies the byte-level faults. The reader cuts lines with the shared
//! [`LineBuffer`], answers undecodable requests itself and forwards the rest to the device
//! thread; `STOP` also takes effect at once, even while the device thread is busy moving.

use crate::device::{Device, SimConfig};
use crate::faults::damage;
use crate::material::Material;
use goniod::device::protocol::{decode_line, Command, DecodeError, Frame, LineBuffer};
use std::io::{ErrorKind, Read, Write};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Serves one connection until its reader reaches end of file or fails.
pub fn serve<R, W>(mut reader: R, writer: W, cfg: SimConfig, material: Material)
where
    R: Read + Send + 'static,
    W: Write + Send + 'static,
{
    let (out_tx, out_rx) = mpsc::sync_channel::<Vec<u8>>(cfg.buffer_lines.max(1));
    let device = Device::new(cfg.clone(), material, out_tx);
    let writer_cfg = cfg.clone();
    // Weak: the device owns the line's sender, so a strong reference here would keep the
    // line open (and this thread waiting) after the client has gone, and a TCP simulator
    // could never serve its next client.
    let writer_dev = Arc::downgrade(&device);
    let writer_thread =
        std::thread::spawn(move || write_lines(writer, out_rx, &writer_cfg, &writer_dev));
    let (cmd_tx, cmd_rx) = mpsc::channel::<(u32, Command)>();
    let dev = Arc::clone(&device);
    let device_thread = std::thread::spawn(move || dev.run(cmd_rx));

    let mut command_log = cfg.command_log.as_ref().and_then(|p| {
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(p)
            .ok()
    });
    let mut lines = LineBuffer::new();
    let mut buf = [0u8; 4096];
    loop {
        let n = match reader.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => continue,
            Err(e) if e.kind() == ErrorKind::Interrupted => continue,
            Err(_) => break,
        };
        if device.link_down() {
            continue; // the outage fault: nothing sent to the device arrives
        }
        lines.push(&buf[..n], |line| match line {
            Err(e) => device.reply_err(0, e.code(), &e.to_string()),
            Ok(l) if l.iter().all(|b| b.is_ascii_whitespace()) => {}
            Ok(l) => match decode_line(l) {
                Ok((Frame::Request { tag, cmd }, has_crc)) => {
                    if device.crc() && !has_crc {
                        device.reply_err(
                            tag,
                            DecodeError::BadChecksumSuffix.code(),
                            "CRC required",
                        );
                    } else {
                        if cmd == Command::Stop {
                            device.request_stop();
                        }
                        if let Some(f) = command_log.as_mut() {
                            let _ = writeln!(f, "{}", cmd.verb());
                        }
                        let _ = cmd_tx.send((tag, cmd));
                    }
                }
                Ok(_) => device.reply_err(
                    0,
                    goniod::device::protocol::ErrorCode::BadArgument,
                    "not a request",
                ),
                Err(e) => device.reply_err(tag_of(l), e.code(), &e.to_string()),
            },
        });
    }
    drop(cmd_tx);
    device.request_stop();
    let _ = device_thread.join();
    drop(device);
    let _ = writer_thread.join();
}

/// The tag of a line that failed to decode, if it starts with one (so the driver can match the
/// error to its request), else 0.
fn tag_of(line: &[u8]) -> u32 {
    let digits: Vec<u8> = line
        .iter()
        .take_while(|b| b.is_ascii_digit())
        .copied()
        .collect();
    std::str::from_utf8(&digits)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0)
}

fn write_lines<W: Write>(
    mut w: W,
    rx: mpsc::Receiver<Vec<u8>>,
    cfg: &SimConfig,
    dev: &std::sync::Weak<Device>,
) {
    let byte_time = if cfg.baud > 0 {
        10.0 / cfg.baud as f64
    } else {
        0.0
    };
    let mut line_free = Instant::now();
    let mut n: u64 = 0;
    let mut dead = false;
    while let Ok(mut line) = rx.recv() {
        n += 1;
        let fault = cfg.faults.line_fault(cfg.seed, n, line.len());
        damage(&mut line, fault);
        if byte_time > 0.0 {
            // The line is busy until the previous bytes are out; this line then takes its
            // own byte times.
            // `line_free` advances by exact byte times, so an oversleep is caught up on the
            // next lines instead of lowering the rate; only an idle line (more than 5 ms
            // behind) restarts the schedule.
            let now = Instant::now();
            if line_free > now {
                std::thread::sleep(line_free - now);
            } else if now - line_free > Duration::from_millis(5) {
                line_free = now;
            }
            line_free += Duration::from_secs_f64(byte_time * line.len() as f64);
        }
        if dead || dev.upgrade().is_some_and(|d| d.link_down()) {
            // Keep draining so producers never block on a dead line.
            continue;
        }
        dead = !write_fully(&mut w, &line);
    }
}

/// Writes all of `line`, waiting out a full output buffer (a slow reader is back-pressure, not
/// a reason to lose the line). False when the line is gone for good.
fn write_fully<W: Write>(w: &mut W, line: &[u8]) -> bool {
    let mut off = 0;
    while off < line.len() {
        match w.write(&line[off..]) {
            Ok(0) => return false,
            Ok(k) => off += k,
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                ) => {}
            Err(_) => return false,
        }
    }
    true
}

/// Serves the simulator on a fresh pseudo-terminal: prints `pty <slave path>` as the first
/// stdout line and serves until killed.
pub fn serve_pty(cfg: SimConfig, material: Material) -> anyhow::Result<()> {
    use anyhow::Context;
    let (master, slave) = serialport::TTYPort::pair().context("cannot open a pseudo-terminal")?;
    let path = serialport::SerialPort::name(&slave).context("pty has no slave name")?;
    println!("pty {path}");
    std::io::stdout().flush()?;
    let mut reader = master
        .try_clone_native()
        .context("cannot clone the pty master")?;
    let _ = serialport::SerialPort::set_timeout(&mut reader, Duration::from_millis(200));
    // Keep the slave open: while no client has it open, reads on the master would fail.
    let _keep = slave;
    serve(reader, master, cfg, material);
    Ok(())
}

/// Serves the simulator on TCP: prints `tcp <addr>` and serves one client at a time.
pub fn serve_tcp(addr: &str, cfg: SimConfig, material: Material) -> anyhow::Result<()> {
    use anyhow::Context;
    let listener =
        std::net::TcpListener::bind(addr).with_context(|| format!("cannot bind {addr}"))?;
    println!("tcp {}", listener.local_addr()?);
    std::io::stdout().flush()?;
    for conn in listener.incoming() {
        let conn = match conn {
            Ok(c) => c,
            Err(_) => continue,
        };
        let _ = conn.set_nodelay(true);
        let reader = conn.try_clone().context("cannot clone the TCP stream")?;
        serve(reader, conn, cfg.clone(), material.clone());
    }
    Ok(())
}

/// Blocking reads from the driver side of a [`MemoryTransport`](goniod::device::MemoryTransport).
struct PeerReader {
    rx: tokio::sync::mpsc::Receiver<Vec<u8>>,
    pending: Vec<u8>,
}

impl Read for PeerReader {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.pending.is_empty() {
            match self.rx.blocking_recv() {
                Some(b) => self.pending = b,
                None => return Ok(0),
            }
        }
        let n = buf.len().min(self.pending.len());
        buf[..n].copy_from_slice(&self.pending[..n]);
        self.pending.drain(..n);
        Ok(n)
    }
}

/// Blocking writes to the driver side of a memory transport.
struct PeerWriter {
    tx: tokio::sync::mpsc::Sender<Result<Vec<u8>, String>>,
}

impl Write for PeerWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.tx
            .blocking_send(Ok(buf.to_vec()))
            .map_err(|_| std::io::Error::new(ErrorKind::BrokenPipe, "driver gone"))?;
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Serves the simulator in-process over a memory transport, on its own threads (call it from
/// outside async code or from `spawn_blocking`; it returns at once). For tests and demos that
/// need no pty.
pub fn serve_memory(
    peer: goniod::device::transport::MemoryPeer,
    cfg: SimConfig,
    material: Material,
) {
    std::thread::spawn(move || {
        let reader = PeerReader {
            rx: peer.rx,
            pending: Vec::new(),
        };
        serve(reader, PeerWriter { tx: peer.tx }, cfg, material);
    });
}
