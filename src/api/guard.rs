//! Only the operator's own pages drive the instrument.
//!
//! The daemon listens on loopback without a token by default, and a browser will send some
//! requests to any address a web page names without asking anyone: "simple" POSTs with a
//! `text/plain`, form or multipart body, cross-site, and (after DNS rebinding) with the
//! attacker's host name. Three checks close that door, in this order:
//!
//! 1. **Host** (every request, reads too: a rebound page reads data): the `Host` header must
//!    be the address the daemon listens on, its loopback equivalents (`localhost:PORT`,
//!    `127.0.0.1:PORT`, `[::1]:PORT`) when it listens on loopback, or a name in
//!    `[api] allowed_hosts`. Otherwise 403.
//! 2. **Origin** (state-changing requests, i.e. anything but GET, HEAD and OPTIONS): an
//!    `Origin` header must be the daemon's own origin (the scheme and the request's own Host),
//!    and `Sec-Fetch-Site` must not be `cross-site` or `same-site` (another origin of the same
//!    site). Requests without either header (curl, scripts, `goniod status`) pass. Otherwise
//!    403, and one warning in the log naming the origin and host.
//! 3. **Content type** (state-changing requests): `Content-Type: application/json`, even on
//!    endpoints without a body (home, stop, pause, resume, abort). A browser cannot send that
//!    type cross-site without a CORS preflight, which this daemon never grants. Otherwise 415.
//!    `POST /api/plans/parse` also takes `text/plain` (the plan file as typed): it only
//!    translates text and changes nothing.
//!
//! The request target is also bounded ([`URI_LIMIT`], 414), before anything else reads it.
//! The token check ([`super::auth`]) runs between the origin and the content-type checks.

use super::error::{ApiError, URI_LIMIT};
use super::AppState;
use axum::extract::connect_info::{ConnectInfo, Connected};
use axum::extract::{Request, State};
use axum::http::{header, HeaderMap, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::serve::IncomingStream;
use std::net::SocketAddr;

/// The local address a connection was accepted on, recorded per connection so the Host check
/// knows the real port when `listen` asks the OS for one (`127.0.0.1:0`). Serve the router with
/// `into_make_service_with_connect_info::<ServerAddr>()`; without it the configured `listen`
/// address is used.
#[derive(Clone, Copy, Debug)]
pub struct ServerAddr(pub Option<SocketAddr>);

impl Connected<IncomingStream<'_, tokio::net::TcpListener>> for ServerAddr {
    fn connect_info(stream: IncomingStream<'_, tokio::net::TcpListener>) -> ServerAddr {
        ServerAddr(stream.io().local_addr().ok())
    }
}

/// Endpoints that change nothing and take a non-JSON body.
const TEXT_BODY_PATHS: &[&str] = &["/api/plans/parse"];

fn is_safe(m: &Method) -> bool {
    matches!(*m, Method::GET | Method::HEAD | Method::OPTIONS)
}

/// The request's authority: the `Host` header, or the URI's authority (HTTP/2).
fn request_host(req: &Request) -> Option<String> {
    req.headers()
        .get(header::HOST)
        .and_then(|v| v.to_str().ok())
        .map(str::to_string)
        .or_else(|| req.uri().authority().map(|a| a.to_string()))
}

/// Splits `host[:port]` (IPv6 literals in brackets) into a lower-case host and the port.
fn split_host(authority: &str) -> (String, Option<u16>) {
    let a = authority.trim().to_ascii_lowercase();
    if let Some(rest) = a.strip_prefix('[') {
        if let Some((h, tail)) = rest.split_once(']') {
            let port = tail.strip_prefix(':').and_then(|p| p.parse().ok());
            return (format!("[{h}]"), port);
        }
    }
    match a.rsplit_once(':') {
        Some((h, p)) if !h.contains(':') => match p.parse() {
            Ok(port) => (h.to_string(), Some(port)),
            Err(_) => (a.clone(), None),
        },
        _ => (a.clone(), None),
    }
}

/// True if `authority` (a Host header) names this daemon listening on `addr`.
pub fn host_allowed(authority: &str, addr: SocketAddr, allowed_hosts: &[String]) -> bool {
    let (host, port) = split_host(authority);
    let port = port.unwrap_or(80);
    if port == addr.port() {
        let own = match addr {
            SocketAddr::V4(a) => a.ip().to_string(),
            SocketAddr::V6(a) => format!("[{}]", a.ip()),
        };
        if host == own {
            return true;
        }
        if addr.ip().is_loopback() && matches!(host.as_str(), "localhost" | "127.0.0.1" | "[::1]") {
            return true;
        }
    }
    allowed_hosts.iter().any(|entry| {
        let (h, p) = split_host(entry);
        !h.is_empty() && h == host && p.map_or(port == addr.port(), |p| p == port)
    })
}

/// Why the request's `Origin` or `Sec-Fetch-Site` marks it as coming from another site.
fn foreign_origin(headers: &HeaderMap, host: &str) -> Option<String> {
    if let Some(site) = headers.get("sec-fetch-site").and_then(|v| v.to_str().ok()) {
        let site = site.trim().to_ascii_lowercase();
        if site == "cross-site" || site == "same-site" {
            return Some(format!("Sec-Fetch-Site: {site}"));
        }
    }
    let origin = headers.get(header::ORIGIN)?;
    let Ok(origin) = origin.to_str() else {
        return Some("an Origin header that is not text".into());
    };
    let own = origin
        .strip_prefix("http://")
        .or_else(|| origin.strip_prefix("https://"))
        .is_some_and(|rest| rest.eq_ignore_ascii_case(host));
    if own {
        None
    } else {
        Some(format!("Origin: {origin}"))
    }
}

fn is_json(headers: &HeaderMap) -> bool {
    media_type(headers).is_some_and(|m| m == "application/json")
}

fn media_type(headers: &HeaderMap) -> Option<String> {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .map(|v| {
            v.split(';')
                .next()
                .unwrap_or("")
                .trim()
                .to_ascii_lowercase()
        })
}

/// Middleware: URI length, Host and Origin checks (see the module doc).
pub async fn check_site(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let target_len = req.uri().path_and_query().map_or(0, |pq| pq.as_str().len());
    if target_len > URI_LIMIT {
        return ApiError::UriTooLong(URI_LIMIT).into_response();
    }
    let addr = req
        .extensions()
        .get::<ConnectInfo<ServerAddr>>()
        .and_then(|c| c.0 .0)
        .unwrap_or(state.config.listen);
    let Some(host) = request_host(&req) else {
        tracing::warn!(method = %req.method(), path = %req.uri().path(), "refused a request without a Host header");
        return ApiError::Forbidden("the request has no Host header".into()).into_response();
    };
    if !host_allowed(&host, addr, &state.config.api.allowed_hosts) {
        tracing::warn!(
            host = %host,
            origin = req.headers().get(header::ORIGIN).and_then(|v| v.to_str().ok()).unwrap_or(""),
            method = %req.method(),
            path = %req.uri().path(),
            "refused a request for a host this daemon does not serve"
        );
        return ApiError::Forbidden(format!(
            "Host {host:?} is not this daemon's address ({addr}); add it to [api] allowed_hosts to serve it"
        ))
        .into_response();
    }
    if !is_safe(req.method()) {
        if let Some(why) = foreign_origin(req.headers(), &host) {
            tracing::warn!(
                host = %host,
                origin = req.headers().get(header::ORIGIN).and_then(|v| v.to_str().ok()).unwrap_or(""),
                sec_fetch_site = req.headers().get("sec-fetch-site").and_then(|v| v.to_str().ok()).unwrap_or(""),
                method = %req.method(),
                path = %req.uri().path(),
                "refused a cross-site request"
            );
            return ApiError::Forbidden(format!(
                "cross-site request refused ({why}): only the daemon's own pages may change state"
            ))
            .into_response();
        }
    }
    next.run(req).await
}

/// Middleware: state-changing requests must declare a JSON body (see the module doc).
pub async fn require_json(req: Request, next: Next) -> Response {
    if is_safe(req.method()) || is_json(req.headers()) {
        return next.run(req).await;
    }
    let media = media_type(req.headers());
    if TEXT_BODY_PATHS.contains(&req.uri().path()) && media.as_deref() == Some("text/plain") {
        return next.run(req).await;
    }
    let given = media.map_or_else(
        || "no Content-Type".to_string(),
        |m| format!("Content-Type {m}"),
    );
    ApiError::UnsupportedMedia(format!(
        "{} {} needs Content-Type: application/json (got {given}), even without a body",
        req.method(),
        req.uri().path()
    ))
    .into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn addr(s: &str) -> SocketAddr {
        s.parse().unwrap()
    }

    #[test]
    fn hosts_are_the_listen_address_or_named() {
        let lo = addr("127.0.0.1:8080");
        for ok in [
            "127.0.0.1:8080",
            "localhost:8080",
            "LOCALHOST:8080",
            "[::1]:8080",
        ] {
            assert!(host_allowed(ok, lo, &[]), "{ok}");
        }
        for bad in [
            "evil.example:8080",
            "127.0.0.1:8081",
            "localhost",
            "127.0.0.1",
            "127.0.0.1.evil.example:8080",
            "",
        ] {
            assert!(!host_allowed(bad, lo, &[]), "{bad}");
        }
        let named = vec!["gonio.lab".to_string(), "proxy.lab:443".to_string()];
        assert!(host_allowed("gonio.lab:8080", lo, &named));
        assert!(host_allowed("Gonio.Lab:8080", lo, &named));
        assert!(!host_allowed("gonio.lab:9090", lo, &named));
        assert!(host_allowed("proxy.lab:443", lo, &named));
        assert!(!host_allowed("proxy.lab", lo, &named));
        // Loopback names are not equivalent to a non-loopback listen address.
        let lan = addr("192.168.1.5:8080");
        assert!(host_allowed("192.168.1.5:8080", lan, &[]));
        assert!(!host_allowed("localhost:8080", lan, &[]));
        let v6 = addr("[::1]:8080");
        assert!(host_allowed("[::1]:8080", v6, &[]));
        assert!(host_allowed("localhost:8080", v6, &[]));
    }

    #[test]
    fn origins_must_be_our_own() {
        let h = |pairs: &[(&'static str, &'static str)]| {
            let mut m = HeaderMap::new();
            for (k, v) in pairs {
                m.insert(*k, v.parse().unwrap());
            }
            m
        };
        let host = "127.0.0.1:8080";
        assert!(foreign_origin(&h(&[]), host).is_none());
        assert!(foreign_origin(&h(&[("origin", "http://127.0.0.1:8080")]), host).is_none());
        assert!(foreign_origin(&h(&[("sec-fetch-site", "same-origin")]), host).is_none());
        assert!(foreign_origin(&h(&[("sec-fetch-site", "none")]), host).is_none());
        assert!(foreign_origin(&h(&[("origin", "http://evil.example")]), host).is_some());
        assert!(foreign_origin(&h(&[("origin", "null")]), host).is_some());
        assert!(foreign_origin(&h(&[("origin", "http://127.0.0.1:8081")]), host).is_some());
        assert!(foreign_origin(&h(&[("sec-fetch-site", "cross-site")]), host).is_some());
        assert!(foreign_origin(&h(&[("sec-fetch-site", "same-site")]), host).is_some());
    }
}
