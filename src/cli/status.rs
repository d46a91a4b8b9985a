//! `goniod status`: asks a running daemon how it is (health, device, scans, jobs).
//!
//! It speaks plain HTTP/1.1 to the daemon's loopback address from the same configuration the
//! daemon reads, so `goniod status` with no arguments finds a default `goniod serve`.

use anyhow::{bail, Context, Result};
use goniod::config::Config;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `goniod status`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The daemon's address (default: `listen` from the configuration).
    #[arg(long)]
    pub address: Option<SocketAddr>,
    /// Configuration file the daemon runs with.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print the raw JSON documents.
    #[arg(long)]
    pub json: bool,
}

/// GET `path` and parse the JSON body; bounded by timeouts.
fn get(addr: SocketAddr, path: &str) -> Result<serde_json::Value> {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(3))
        .with_context(|| format!("no goniod daemon answers at {addr}"))?;
    s.set_read_timeout(Some(Duration::from_secs(10)))?;
    s.set_write_timeout(Some(Duration::from_secs(10)))?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nAccept: application/json\r\nConnection: close\r\n\r\n"
    )?;
    let mut raw = Vec::new();
    s.take(64 << 20).read_to_end(&mut raw)?;
    let text = String::from_utf8_lossy(&raw);
    let Some((head, body)) = text.split_once("\r\n\r\n") else {
        bail!("{addr}{path}: not an HTTP response");
    };
    let status = head.split_whitespace().nth(1).unwrap_or("");
    if status != "200" {
        bail!("{addr}{path}: HTTP {status}");
    }
    let body = if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        dechunk(body)
    } else {
        body.to_string()
    };
    serde_json::from_str(&body).with_context(|| format!("{addr}{path}: body is not JSON"))
}

/// Decodes a chunked HTTP body.
fn dechunk(mut s: &str) -> String {
    let mut out = String::new();
    while let Some((len, rest)) = s.split_once("\r\n") {
        let n = usize::from_str_radix(len.trim(), 16).unwrap_or(0);
        if n == 0 || rest.len() < n {
            break;
        }
        out.push_str(&rest[..n]);
        s = rest[n..].trim_start_matches("\r\n");
    }
    out
}

pub fn run(a: Args) -> Result<()> {
    let addr = match a.address {
        Some(x) => x,
        None => Config::load(a.config.as_deref())?.listen,
    };
    let health = get(addr, "/api/health")?;
    let device = get(addr, "/api/device")?;
    let scans = get(addr, "/api/scans")?;
    let jobs = get(addr, "/api/jobs")?;
    if a.json {
        let all =
            serde_json::json!({"health": health, "device": device, "scans": scans, "jobs": jobs});
        println!("{}", serde_json::to_string_pretty(&all)?);
        return Ok(());
    }
    println!(
        "goniod {} at http://{addr}, up {:.0} s",
        health["version"].as_str().unwrap_or("?"),
        health["uptime_s"].as_f64().unwrap_or(0.0)
    );
    println!(
        "device: {} ({} {}, firmware {})",
        device["state"].as_str().unwrap_or("?"),
        device["identity"]["vendor"].as_str().unwrap_or("?"),
        device["identity"]["model"].as_str().unwrap_or("?"),
        device["identity"]["firmware"].as_str().unwrap_or("?")
    );
    if let Some(err) = device["error"].as_str() {
        println!("  error: {err}");
    }
    let empty = Vec::new();
    let scans = scans.as_array().unwrap_or(&empty);
    println!("scans: {}", scans.len());
    for s in scans.iter().rev().take(10) {
        println!(
            "  #{:<4} {:<10} {:>9}/{:<9} eta {:>7.0} s  {}",
            s["id"],
            s["state"].as_str().unwrap_or("?"),
            s["progress"]["done"],
            s["progress"]["total"],
            s["progress"]["eta_s"].as_f64().unwrap_or(0.0),
            s["material"].as_str().unwrap_or("")
        );
    }
    let jobs = jobs.as_array().unwrap_or(&empty);
    println!("jobs: {}", jobs.len());
    for j in jobs.iter().rev().take(10) {
        println!(
            "  #{:<4} {:<8} {:<8} {:>4.0}%  {}",
            j["id"],
            j["kind"].as_str().unwrap_or("?"),
            j["state"].as_str().unwrap_or("?"),
            100.0 * j["progress"].as_f64().unwrap_or(0.0),
            j["error"].as_str().unwrap_or("")
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn dechunks() {
        assert_eq!(
            super::dechunk("4\r\nWiki\r\n5\r\npedia\r\n0\r\n\r\n"),
            "Wikipedia"
        );
    }
}
