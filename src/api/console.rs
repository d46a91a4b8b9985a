//! The operator console: the static files of `web/`, compiled into the binary and served at `/`.
//!
//! The console is plain ES modules and CSS (no bundler, no build step, nothing fetched from the
//! internet), so the daemon stays one self-contained executable and a lab machine without
//! internet access gets the same page. Assets live in a fixed table: a request names an entry or
//! gets a 404, so no path from the URL ever reaches the file system and there is nothing to
//! traverse. Each response carries an `ETag` and `Cache-Control: no-cache`, so a browser
//! revalidates (cheap 304s) and never runs a stale console against a newer daemon.

use super::error::ApiError;
use super::AppState;
use axum::extract::Path;
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;

/// One embedded file.
struct Asset {
    /// URL path below `/` (the file's name in `web/`).
    name: &'static str,
    content_type: &'static str,
    body: &'static [u8],
}

const HTML: &str = "text/html; charset=utf-8";
const JS: &str = "text/javascript; charset=utf-8";
const CSS: &str = "text/css; charset=utf-8";
const SVG: &str = "image/svg+xml";

/// Every file of `web/`; a unit test checks that none is missing.
const ASSETS: &[Asset] = &[
    Asset {
        name: "index.html",
        content_type: HTML,
        body: include_bytes!("../../web/index.html"),
    },
    Asset {
        name: "style.css",
        content_type: CSS,
        body: include_bytes!("../../web/style.css"),
    },
    Asset {
        name: "favicon.svg",
        content_type: SVG,
        body: include_bytes!("../../web/favicon.svg"),
    },
    Asset {
        name: "app.js",
        content_type: JS,
        body: include_bytes!("../../web/app.js"),
    },
    Asset {
        name: "api.js",
        content_type: JS,
        body: include_bytes!("../../web/api.js"),
    },
    Asset {
        name: "dom.js",
        content_type: JS,
        body: include_bytes!("../../web/dom.js"),
    },
    Asset {
        name: "device.js",
        content_type: JS,
        body: include_bytes!("../../web/device.js"),
    },
    Asset {
        name: "plan.js",
        content_type: JS,
        body: include_bytes!("../../web/plan.js"),
    },
    Asset {
        name: "live.js",
        content_type: JS,
        body: include_bytes!("../../web/live.js"),
    },
    Asset {
        name: "hemisphere.js",
        content_type: JS,
        body: include_bytes!("../../web/hemisphere.js"),
    },
    Asset {
        name: "jobs.js",
        content_type: JS,
        body: include_bytes!("../../web/jobs.js"),
    },
    Asset {
        name: "results.js",
        content_type: JS,
        body: include_bytes!("../../web/results.js"),
    },
];

/// The page may load only its own scripts, styles and API; images may also be blobs/data URLs
/// (the hemisphere plot and downloads are made in the page).
const CSP: &str = "default-src 'self'; img-src 'self' data: blob:; object-src 'none'; \
                   base-uri 'none'; frame-ancestors 'none'; form-action 'self'";

fn find(name: &str) -> Option<&'static Asset> {
    ASSETS.iter().find(|a| a.name == name)
}

/// A strong validator from the content (FNV-1a, 64 bit): cheap, stable across builds of the
/// same files, and different whenever a file changes.
fn etag(body: &[u8]) -> String {
    format!("\"{:016x}\"", crate::rng::fnv1a(body))
}

fn serve(asset: &'static Asset, headers: &HeaderMap) -> Response {
    let tag = etag(asset.body);
    let fresh = headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|t| t.trim() == tag || t.trim() == "*"));
    let mut res = if fresh {
        StatusCode::NOT_MODIFIED.into_response()
    } else {
        (
            [(
                header::CONTENT_TYPE,
                HeaderValue::from_static(asset.content_type),
            )],
            asset.body,
        )
            .into_response()
    };
    let h = res.headers_mut();
    if let Ok(v) = HeaderValue::from_str(&tag) {
        h.insert(header::ETAG, v);
    }
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    if asset.content_type == HTML {
        h.insert(
            header::CONTENT_SECURITY_POLICY,
            HeaderValue::from_static(CSP),
        );
        h.insert(
            header::REFERRER_POLICY,
            HeaderValue::from_static("no-referrer"),
        );
    }
    res
}

async fn index(headers: HeaderMap) -> Response {
    match find("index.html") {
        Some(a) => serve(a, &headers),
        None => ApiError::NotFound("the console is not built in".into()).into_response(),
    }
}

async fn asset(Path(name): Path<String>, headers: HeaderMap) -> Response {
    match find(&name) {
        Some(a) => serve(a, &headers),
        None => ApiError::NotFound(format!("no console file {name:?}")).into_response(),
    }
}

/// `GET /` (the page) and `GET /{file}` (its modules, style and icon).
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/", get(index))
        .route("/index.html", get(index))
        .route("/{file}", get(asset))
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::Body;
    use axum::http::Request;
    use tower::ServiceExt;

    /// The console router alone, with a unit state type: it needs none of the daemon's state.
    fn app() -> Router {
        Router::new()
            .route("/", get(index))
            .route("/{file}", get(asset))
            .fallback(|| async { ApiError::NotFound("no such endpoint".into()) })
    }

    async fn get_path(path: &str, if_none_match: Option<&str>) -> Response {
        let mut req = Request::builder().uri(path);
        if let Some(t) = if_none_match {
            req = req.header(header::IF_NONE_MATCH, t);
        }
        app()
            .oneshot(req.body(Body::empty()).unwrap())
            .await
            .unwrap()
    }

    fn content_type(r: &Response) -> &str {
        r.headers()
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
    }

    #[tokio::test]
    async fn serves_each_kind_with_its_content_type() {
        let r = get_path("/", None).await;
        assert_eq!(r.status(), StatusCode::OK);
        assert_eq!(content_type(&r), HTML);
        assert!(r.headers().contains_key(header::CONTENT_SECURITY_POLICY));
        assert_eq!(r.headers()[header::CACHE_CONTROL], "no-cache");
        for (path, ct) in [
            ("/app.js", JS),
            ("/hemisphere.js", JS),
            ("/style.css", CSS),
            ("/favicon.svg", SVG),
        ] {
            let r = get_path(path, None).await;
            assert_eq!(r.status(), StatusCode::OK, "{path}");
            assert_eq!(content_type(&r), ct, "{path}");
            assert_eq!(r.headers()[header::X_CONTENT_TYPE_OPTIONS], "nosniff");
        }
    }

    #[tokio::test]
    async fn revalidation_answers_304() {
        let r = get_path("/app.js", None).await;
        let tag = r.headers()[header::ETAG].to_str().unwrap().to_string();
        let r = get_path("/app.js", Some(&tag)).await;
        assert_eq!(r.status(), StatusCode::NOT_MODIFIED);
        let r = get_path("/app.js", Some("\"0000\"")).await;
        assert_eq!(r.status(), StatusCode::OK);
    }

    #[tokio::test]
    async fn unknown_and_traversing_paths_are_404() {
        for path in [
            "/nope.js",
            "/../Cargo.toml",
            "/%2e%2e/Cargo.toml",
            "/..%2fCargo.toml",
            "/web/app.js",
            "/app.js/",
            "/.%2e/src/main.rs",
            "/%2e%2e%2f%2e%2e%2fetc%2fpasswd",
        ] {
            let r = get_path(path, None).await;
            assert_eq!(r.status(), StatusCode::NOT_FOUND, "{path}");
            assert!(content_type(&r).starts_with("application/json"), "{path}");
        }
    }

    #[test]
    fn every_web_file_is_embedded() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("web");
        for e in std::fs::read_dir(&dir).unwrap() {
            let name = e.unwrap().file_name().to_string_lossy().to_string();
            assert!(
                find(&name).is_some(),
                "web/{name} is not in console::ASSETS"
            );
        }
        for a in ASSETS {
            assert!(!a.body.is_empty(), "{} is empty", a.name);
        }
    }
}
