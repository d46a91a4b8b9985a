//! `goniod status`: asks a running daemon how it is (health, device, scans, jobs).
//!
//! It speaks plain HTTP/1.1 to the daemon's loopback address from the same configuration the
//! daemon reads, so `goniod status` with no arguments finds a default `goniod serve`.
//!
//! Every string from the daemon is printed through [`goniod::text`]'s escaping: a material
//! name stored with an ANSI escape sequence or a bidi override shows as `\x1b[...` or
//! `\u{202e}`, it never steers the terminal.

use anyhow::{bail, Context, Result};
use goniod::config::Config;
use goniod::text::{escape_controls, json_for_terminal};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `goniod status`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The daemon's address, `HOST:PORT` or as `status` prints it, `http://HOST:PORT[/api]`
    /// (default: `listen` from the configuration).
    #[arg(long)]
    pub address: Option<String>,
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

/// Reads a daemon address: `HOST:PORT`, or a URL `http://HOST:PORT` with an optional `/`,
/// `/api` or `/api/` after it. `https` is refused (the daemon speaks plain HTTP; put a proxy's
/// own client in front of it instead).
fn parse_address(text: &str) -> Result<SocketAddr> {
    use std::net::ToSocketAddrs;
    let t = text.trim();
    if t.to_ascii_lowercase().starts_with("https://") {
        bail!("--address {t}: goniod speaks plain HTTP; give http://HOST:PORT or HOST:PORT");
    }
    let rest = match t.get(..7) {
        Some(scheme) if scheme.eq_ignore_ascii_case("http://") => &t[7..],
        _ => t,
    };
    let hostport = rest
        .trim_end_matches('/')
        .trim_end_matches("/api")
        .trim_end_matches('/');
    if hostport.contains('/') {
        bail!("--address {t}: give http://HOST:PORT or HOST:PORT (no path beyond /api)");
    }
    let mut addrs = hostport
        .to_socket_addrs()
        .with_context(|| format!("--address {t}: not HOST:PORT or http://HOST:PORT"))?;
    addrs
        .next()
        .with_context(|| format!("--address {t}: the name resolves to no address"))
}

pub fn run(a: Args) -> Result<()> {
    let addr = match &a.address {
        Some(x) => parse_address(x)?,
        None => Config::load(a.config.as_deref())?.listen,
    };
    let health = get(addr, "/api/health")?;
    let device = get(addr, "/api/device")?;
    let scans = get(addr, "/api/scans")?;
    let jobs = get(addr, "/api/jobs")?;
    if a.json {
        let all =
            serde_json::json!({"health": health, "device": device, "scans": scans, "jobs": jobs});
        println!(
            "{}",
            json_for_terminal(&serde_json::to_string_pretty(&all)?)
        );
        return Ok(());
    }
    print!("{}", render(&health, &device, &scans, &jobs, addr));
    Ok(())
}

/// A stored string for the terminal: `?` when absent, control characters escaped.
fn text(v: &serde_json::Value) -> String {
    escape_controls(v.as_str().unwrap_or("?")).into_owned()
}

/// The human-readable report.
fn render(
    health: &serde_json::Value,
    device: &serde_json::Value,
    scans: &serde_json::Value,
    jobs: &serde_json::Value,
    addr: SocketAddr,
) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "goniod {} at http://{addr}, up {:.0} s",
        text(&health["version"]),
        health["uptime_s"].as_f64().unwrap_or(0.0)
    );
    let _ = writeln!(
        out,
        "device: {} ({} {}, firmware {})",
        text(&device["state"]),
        text(&device["identity"]["vendor"]),
        text(&device["identity"]["model"]),
        text(&device["identity"]["firmware"])
    );
    if device["error"].is_string() {
        let _ = writeln!(out, "  error: {}", text(&device["error"]));
    }
    let empty = Vec::new();
    let scans = scans.as_array().unwrap_or(&empty);
    let _ = writeln!(out, "scans: {}", scans.len());
    for s in scans.iter().rev().take(10) {
        let reason = s["state_reason"]
            .as_str()
            .map(|r| format!(" ({})", escape_controls(r)))
            .unwrap_or_default();
        let operator = s["provenance"]["operator"]
            .as_str()
            .map(|o| format!(" [operator {}]", escape_controls(o)))
            .unwrap_or_default();
        let _ = writeln!(
            out,
            "  #{:<4} {:<10} {:>9}/{:<9} eta {:>7.0} s  {}{operator}{reason}",
            s["id"],
            text(&s["state"]),
            s["progress"]["done"],
            s["progress"]["total"],
            s["progress"]["eta_s"].as_f64().unwrap_or(0.0),
            escape_controls(s["material"].as_str().unwrap_or(""))
        );
    }
    let jobs = jobs.as_array().unwrap_or(&empty);
    let _ = writeln!(out, "jobs: {}", jobs.len());
    for j in jobs.iter().rev().take(10) {
        let _ = writeln!(
            out,
            "  #{:<4} {:<8} {:<8} {:>4.0}%  {}",
            j["id"],
            text(&j["kind"]),
            text(&j["state"]),
            100.0 * j["progress"].as_f64().unwrap_or(0.0),
            escape_controls(j["error"].as_str().unwrap_or(""))
        );
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn stored_control_characters_never_reach_the_terminal() {
        use goniod::text::{is_bidi_control, is_control};
        let nasty = "x\u{1b}]0;owned\u{7}\u{1b}[2J\u{202e}gnp.exe\u{0}\u{9b}";
        let scans = serde_json::json!([{"id": 1, "state": "done", "state_reason": nasty,
            "material": nasty, "progress": {"done": 1, "total": 1, "eta_s": 0},
            "provenance": {"operator": nasty}}]);
        let jobs = serde_json::json!([{"id": 1, "kind": nasty, "state": "failed", "progress": 1, "error": nasty}]);
        let device =
            serde_json::json!({"state": "idle", "identity": {"vendor": nasty}, "error": nasty});
        let out = super::render(
            &serde_json::json!({"version": nasty, "uptime_s": 1}),
            &device,
            &scans,
            &jobs,
            "127.0.0.1:1".parse().unwrap(),
        );
        assert!(
            !out.chars()
                .any(|c| (is_control(c) && c != '\n') || is_bidi_control(c)),
            "{out:?}"
        );
        assert!(
            out.contains("\\x1b[2J") && out.contains("\\u{202e}"),
            "{out}"
        );
    }

    #[test]
    fn addresses_as_status_prints_them_are_accepted() {
        let want: std::net::SocketAddr = "127.0.0.1:8080".parse().unwrap();
        for form in [
            "127.0.0.1:8080",
            "http://127.0.0.1:8080",
            "http://127.0.0.1:8080/",
            "HTTP://127.0.0.1:8080/api/",
            " http://127.0.0.1:8080/api ",
        ] {
            assert_eq!(super::parse_address(form).unwrap(), want, "{form}");
        }
        assert_eq!(super::parse_address("localhost:8080").unwrap().port(), 8080);
        for bad in [
            "https://127.0.0.1:8080",
            "http://127.0.0.1:8080/api/scans",
            "nowhere",
            "",
        ] {
            let e = super::parse_address(bad).unwrap_err().to_string();
            assert!(e.contains("--address"), "{bad}: {e}");
        }
    }

    #[test]
    fn dechunks() {
        assert_eq!(
            super::dechunk("4\r\nWiki\r\n5\r\npedia\r\n0\r\n\r\n"),
            "Wikipedia"
        );
    }
}
