//! `GET /api/` (and `/api`): where to start, for a person with curl or a browser.
//!
//! The answer links the OpenAPI document, the operator console and the event stream, and
//! lists every operation with its one-line summary (the same table the OpenAPI document's
//! summaries come from). A browser (`Accept: text/html`) gets the same as a small HTML page.

use super::openapi::OPERATIONS;
use axum::http::{header, HeaderMap};
use axum::response::{Html, IntoResponse, Response};
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

/// `GET /api/` body.
#[derive(Debug, Serialize, ToSchema)]
pub struct ApiIndex {
    pub name: &'static str,
    pub version: &'static str,
    /// The OpenAPI 3.1 document describing every operation and schema.
    pub openapi: &'static str,
    /// The operator console (web page).
    pub console: &'static str,
    /// Server-sent events.
    pub events: &'static str,
    pub operations: Vec<IndexEntry>,
}

/// One operation of the index.
#[derive(Debug, Serialize, ToSchema)]
pub struct IndexEntry {
    pub method: String,
    pub path: &'static str,
    pub summary: &'static str,
}

fn index_body() -> ApiIndex {
    ApiIndex {
        name: "goniod",
        version: crate::VERSION,
        openapi: "/api/openapi.json",
        console: "/",
        events: "/api/events",
        operations: OPERATIONS
            .iter()
            .map(|(method, path, summary, _)| IndexEntry {
                method: method.to_ascii_uppercase(),
                path,
                summary,
            })
            .collect(),
    }
}

/// Escapes text for HTML element content and attribute values.
fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn index_html(i: &ApiIndex) -> String {
    let mut rows = String::new();
    for e in &i.operations {
        rows.push_str(&format!(
            "<tr><td>{}</td><td><code>{}</code></td><td>{}</td></tr>\n",
            e.method,
            esc(e.path),
            esc(e.summary)
        ));
    }
    format!(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>goniod API</title></head>\n\
         <body><h1>goniod {} REST API</h1>\n<ul>\n\
         <li><a href=\"{}\">OpenAPI document</a></li>\n\
         <li><a href=\"{}\">Operator console</a></li>\n\
         <li>Events: <code>{}</code> (server-sent events)</li>\n</ul>\n\
         <table>\n<tr><th>method</th><th>path</th><th>what</th></tr>\n{rows}</table>\n</body></html>\n",
        esc(i.version),
        i.openapi,
        i.console,
        i.events
    )
}

#[utoipa::path(get, path = "/api/", tag = "service",
    responses((status = 200, body = ApiIndex, description = "JSON, or an HTML page for `Accept: text/html`")))]
pub async fn index(headers: HeaderMap) -> Response {
    let body = index_body();
    let wants_html = headers
        .get(header::ACCEPT)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|a| a.contains("text/html"));
    if wants_html {
        Html(index_html(&body)).into_response()
    } else {
        Json(body).into_response()
    }
}

/// The index's routes.
pub fn router() -> axum::Router<super::AppState> {
    axum::Router::new()
        .route("/api/", axum::routing::get(index))
        .route("/api", axum::routing::get(index))
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_index_links_the_document_and_the_console() {
        let i = super::index_body();
        let v = serde_json::to_value(&i).unwrap();
        assert_eq!(v["openapi"], "/api/openapi.json");
        assert_eq!(v["console"], "/");
        assert!(i
            .operations
            .iter()
            .any(|e| e.method == "POST" && e.path == "/api/scans"));
        let html = super::index_html(&i);
        assert!(html.contains("href=\"/api/openapi.json\""), "{html}");
        assert!(html.contains("href=\"/\""), "{html}");
    }
}
