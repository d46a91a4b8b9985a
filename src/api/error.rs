//! One error type for the whole API, mapped to status codes in one place.
//!
//! Every error is JSON `{"error": code, "message": ..., "field": ...}`, including the
//! rejections axum makes itself (query strings, path parameters, 404, 405, 413): the
//! [`ApiJson`], [`ApiQuery`] and [`ApiPath`] extractors turn theirs into [`ApiError`]s, and
//! [`json_errors`] rewrites any other error answer that is not JSON yet. Internal errors are
//! logged with their detail and answered with a generic message, so a client never sees
//! database internals; a store error whose cause a client can act on (a full disk, a busy
//! database) says so ([`ApiError::from_store`]).

use crate::store::StoreError;
use crate::text::TextError;
use axum::extract::rejection::{JsonRejection, PathRejection, QueryRejection};
use axum::extract::Request;
use axum::http::StatusCode;
use axum::http::{header, HeaderValue};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

/// The body of every error response.
#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorBody {
    /// Stable machine-readable code, e.g. `not_found`, `validation`.
    pub error: &'static str,
    /// Human-readable explanation.
    pub message: String,
    /// The offending field, as a path like `plan.incident[1].theta`, when there is one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

/// Everything a handler can fail with.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// 400: the body is not JSON or not well-formed.
    #[error("{0}")]
    Malformed(String),
    /// 400: a query string or path parameter that does not parse; `field` names it.
    #[error("{message}")]
    BadRequest {
        message: String,
        field: Option<String>,
    },
    /// 401: a mutating request without the configured token.
    #[error("missing or wrong API token")]
    Unauthorized,
    /// 403: the request comes from another site or names a host this daemon does not serve.
    #[error("{0}")]
    Forbidden(String),
    /// 404: no such resource.
    #[error("{0}")]
    NotFound(String),
    /// 405: the path exists, the method does not.
    #[error("{0}")]
    MethodNotAllowed(String),
    /// 409: the resource is not in a state that allows this.
    #[error("{0}")]
    Conflict(String),
    /// 413: the body is larger than the limit.
    #[error("request body larger than {0} bytes")]
    TooLarge(usize),
    /// 414: the request target (path and query) is longer than the limit.
    #[error("request target longer than {0} bytes")]
    UriTooLong(usize),
    /// 415: the body is not declared as JSON.
    #[error("{0}")]
    UnsupportedMedia(String),
    /// 422: well-formed but invalid (wrong types, unknown fields, values out of range).
    #[error("{message}")]
    Validation {
        message: String,
        field: Option<String>,
    },
    /// 503: a part of the service (device, database) is not available.
    #[error("{0}")]
    Unavailable(String),
    /// 507: the database cannot grow (disk full); the message names the cause.
    #[error("{0}")]
    InsufficientStorage(String),
    /// 500: a bug or an I/O failure; logged, not shown.
    #[error("internal error")]
    Internal(String),
}

/// Maximum accepted request body.
pub const BODY_LIMIT: usize = 1 << 20;

/// Maximum accepted request target (path plus query string).
pub const URI_LIMIT: usize = 8 << 10;

/// SQLite's primary result codes that a client can act on (the low byte of an extended code).
const SQLITE_BUSY: i64 = 5;
const SQLITE_LOCKED: i64 = 6;
const SQLITE_IOERR: i64 = 10;
const SQLITE_FULL: i64 = 13;
/// `errno` for "no space left on device" on Linux and the BSDs.
const ENOSPC: i32 = 28;

/// What a store failure means for a client.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StorageCause {
    /// The disk (or the database's size limit) is full: 507.
    Full,
    /// Another connection holds the database lock longer than the busy timeout: 503.
    Busy,
    /// The operating system failed a read or write: 503.
    Io,
    /// Anything else: 500.
    Other,
}

/// Classifies a sqlx error by SQLite's result code (extended codes keep the primary code in
/// their low byte, e.g. SQLITE_IOERR_WRITE = 778) or by the OS error of an I/O failure.
pub fn storage_cause(e: &sqlx::Error) -> StorageCause {
    match e {
        sqlx::Error::Database(db) => {
            let code = db
                .code()
                .and_then(|c| c.parse::<i64>().ok())
                .map(|c| c & 0xff);
            match code {
                Some(SQLITE_FULL) => StorageCause::Full,
                Some(SQLITE_BUSY) | Some(SQLITE_LOCKED) => StorageCause::Busy,
                Some(SQLITE_IOERR) => StorageCause::Io,
                _ => StorageCause::Other,
            }
        }
        sqlx::Error::Io(io) if io.raw_os_error() == Some(ENOSPC) => StorageCause::Full,
        sqlx::Error::Io(_) => StorageCause::Io,
        sqlx::Error::PoolTimedOut => StorageCause::Busy,
        _ => StorageCause::Other,
    }
}

/// The sqlx error inside a store error, if there is one.
fn sqlx_source(e: &StoreError) -> Option<&sqlx::Error> {
    match e {
        StoreError::Sql(s) => Some(s),
        StoreError::Open { source, .. } => Some(source),
        _ => None,
    }
}

impl ApiError {
    pub fn validation(field: impl Into<String>, message: impl Into<String>) -> ApiError {
        ApiError::Validation {
            message: message.into(),
            field: Some(field.into()),
        }
    }

    pub fn internal(e: impl std::fmt::Display) -> ApiError {
        ApiError::Internal(e.to_string())
    }

    /// A store failure as a client should see it: a missing scan is a 404, a full disk a 507
    /// and a busy or failing database a 503, each naming the cause; anything else is internal.
    pub fn from_store(e: StoreError) -> ApiError {
        if let StoreError::NoScan(id) = e {
            return ApiError::NotFound(format!("no scan {id}"));
        }
        let mut cause = sqlx_source(&e)
            .map(storage_cause)
            .unwrap_or(StorageCause::Other);
        if cause == StorageCause::Other && e.is_disk_full() {
            cause = StorageCause::Full;
        }
        if cause == StorageCause::Other && e.is_transient() {
            // PostgreSQL restarting, unreachable or out of connections.
            tracing::warn!(error = %e, "database unavailable");
            return ApiError::Unavailable(
                "the database server is unreachable or restarting; nothing was stored. Retry shortly."
                    .into(),
            );
        }
        match cause {
            StorageCause::Full => {
                tracing::error!(error = %e, "database write refused: disk full");
                ApiError::InsufficientStorage(
                    "the database cannot grow: the disk is full (SQLITE_FULL / ENOSPC); \
                     nothing was stored. Free space on the database's file system and retry."
                        .into(),
                )
            }
            StorageCause::Busy => {
                tracing::warn!(error = %e, "database busy");
                ApiError::Unavailable(
                    "the database is locked by another connection or process (SQLITE_BUSY); \
                     nothing was stored. Retry shortly."
                        .into(),
                )
            }
            StorageCause::Io => {
                tracing::error!(error = %e, "database I/O error");
                ApiError::Unavailable(
                    "the database's file system reported an I/O error; nothing was stored".into(),
                )
            }
            StorageCause::Other => ApiError::internal(e),
        }
    }

    /// As [`ApiError::from_store`] for a query the handler ran itself.
    pub fn from_sql(e: sqlx::Error) -> ApiError {
        Self::from_store(StoreError::Sql(e))
    }

    /// A 405 naming the method and path.
    pub fn method_not_allowed(method: &axum::http::Method, path: &str) -> ApiError {
        ApiError::MethodNotAllowed(format!("{path} does not accept {method}"))
    }

    pub fn status_code(&self) -> StatusCode {
        match self {
            ApiError::Malformed(_) => StatusCode::BAD_REQUEST,
            ApiError::BadRequest { .. } => StatusCode::BAD_REQUEST,
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::Forbidden(_) => StatusCode::FORBIDDEN,
            ApiError::NotFound(_) => StatusCode::NOT_FOUND,
            ApiError::MethodNotAllowed(_) => StatusCode::METHOD_NOT_ALLOWED,
            ApiError::Conflict(_) => StatusCode::CONFLICT,
            ApiError::TooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::UriTooLong(_) => StatusCode::URI_TOO_LONG,
            ApiError::UnsupportedMedia(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::Validation { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::InsufficientStorage(_) => StatusCode::INSUFFICIENT_STORAGE,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    fn code(&self) -> &'static str {
        match self {
            ApiError::Malformed(_) => "malformed_json",
            ApiError::BadRequest { .. } => "bad_request",
            ApiError::Unauthorized => "unauthorized",
            ApiError::Forbidden(_) => "forbidden",
            ApiError::NotFound(_) => "not_found",
            ApiError::MethodNotAllowed(_) => "method_not_allowed",
            ApiError::Conflict(_) => "conflict",
            ApiError::TooLarge(_) => "payload_too_large",
            ApiError::UriTooLong(_) => "uri_too_long",
            ApiError::UnsupportedMedia(_) => "unsupported_media_type",
            ApiError::Validation { .. } => "validation",
            ApiError::Unavailable(_) => "unavailable",
            ApiError::InsufficientStorage(_) => "insufficient_storage",
            ApiError::Internal(_) => "internal",
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let ApiError::Internal(detail) = &self {
            tracing::error!(%detail, "internal error answering a request");
        }
        let field = match &self {
            ApiError::Validation { field, .. } | ApiError::BadRequest { field, .. } => {
                field.clone()
            }
            _ => None,
        };
        let body = ErrorBody {
            error: self.code(),
            message: self.to_string(),
            field,
        };
        (self.status_code(), Json(body)).into_response()
    }
}

impl From<TextError> for ApiError {
    fn from(e: TextError) -> ApiError {
        ApiError::Validation {
            message: e.to_string(),
            field: Some(e.field),
        }
    }
}

/// Splits serde_path_to_error's "path: message" into the field path and the whole text.
fn path_and_message(text: &str, prefix: &str) -> (Option<String>, String) {
    let detail = text.strip_prefix(prefix).unwrap_or(text).to_string();
    let field = detail
        .split_once(": ")
        .map(|(p, _)| p.to_string())
        .filter(|p| !p.is_empty() && !p.contains(' ') && p != ".");
    (field, detail)
}

impl From<QueryRejection> for ApiError {
    fn from(r: QueryRejection) -> ApiError {
        let text = r.body_text();
        let (field, detail) = path_and_message(&text, "Failed to deserialize query string: ");
        let field = field.map(|f| format!("query.{f}"));
        ApiError::BadRequest {
            message: format!("query string: {detail}"),
            field: field.or_else(|| Some("query".into())),
        }
    }
}

impl From<PathRejection> for ApiError {
    fn from(r: PathRejection) -> ApiError {
        use axum::extract::path::ErrorKind;
        match r {
            PathRejection::FailedToDeserializePathParams(e) => {
                let key = match e.kind() {
                    ErrorKind::ParseErrorAtKey { key, .. }
                    | ErrorKind::InvalidUtf8InPathParam { key }
                    | ErrorKind::DeserializeError { key, .. } => Some(key.clone()),
                    _ => None,
                };
                ApiError::BadRequest {
                    message: format!("path: {}", e.body_text()),
                    field: Some(key.map_or_else(|| "path".to_string(), |k| format!("path.{k}"))),
                }
            }
            other => ApiError::internal(other.body_text()),
        }
    }
}

impl From<JsonRejection> for ApiError {
    fn from(r: JsonRejection) -> ApiError {
        match r {
            JsonRejection::JsonDataError(e) => {
                // serde_path_to_error's text is "path: message"; keep the path as the field.
                let text = e.body_text();
                let detail = text
                    .strip_prefix("Failed to deserialize the JSON body into the target type: ")
                    .unwrap_or(&text)
                    .to_string();
                let field = detail
                    .split_once(": ")
                    .map(|(p, _)| p.to_string())
                    .filter(|p| !p.contains(' '));
                ApiError::Validation {
                    message: detail,
                    field,
                }
            }
            JsonRejection::JsonSyntaxError(e) => {
                ApiError::Malformed(syntax_message(&e.body_text()))
            }
            JsonRejection::MissingJsonContentType(e) => ApiError::UnsupportedMedia(e.body_text()),
            JsonRejection::BytesRejection(e) => {
                if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
                    ApiError::TooLarge(BODY_LIMIT)
                } else {
                    ApiError::Malformed(e.body_text())
                }
            }
            other => ApiError::Malformed(other.body_text()),
        }
    }
}

/// A JSON syntax error for people: serde_path_to_error's `plan.?: EOF while parsing ...` becomes
/// `request body is not valid JSON: EOF while parsing ... (inside plan)`; the `?` stands for a
/// key the parser never got to read, so it is not a field path.
fn syntax_message(text: &str) -> String {
    let detail = text
        .strip_prefix("Failed to parse the request body as JSON: ")
        .unwrap_or(text);
    let (path, message) = match detail.split_once(": ") {
        Some((p, m)) if !p.contains(' ') => (p, m),
        _ => ("", detail),
    };
    let known: Vec<&str> = path
        .split('.')
        .take_while(|seg| !seg.is_empty() && !seg.starts_with('?'))
        .collect();
    if known.is_empty() {
        format!("request body is not valid JSON: {message}")
    } else {
        format!(
            "request body is not valid JSON: {message} (inside {})",
            known.join(".")
        )
    }
}

/// `Json<T>` whose rejections are [`ApiError`]s, so malformed bodies get goniod's error shape.
#[derive(Debug, Clone, Copy, Default, axum::extract::FromRequest)]
#[from_request(via(axum::Json), rejection(ApiError))]
pub struct ApiJson<T>(pub T);

impl<T: Serialize> IntoResponse for ApiJson<T> {
    fn into_response(self) -> Response {
        Json(self.0).into_response()
    }
}

/// `Query<T>` whose rejections are [`ApiError`]s naming the parameter (`query.max`).
#[derive(Debug, Clone, Copy, Default, axum::extract::FromRequestParts)]
#[from_request(via(axum::extract::Query), rejection(ApiError))]
pub struct ApiQuery<T>(pub T);

/// `Path<T>` whose rejections are [`ApiError`]s naming the parameter (`path.id`).
#[derive(Debug, Clone, Copy, Default, axum::extract::FromRequestParts)]
#[from_request(via(axum::extract::Path), rejection(ApiError))]
pub struct ApiPath<T>(pub T);

/// Longest plain-text error body that is kept as the message when rewritten as JSON.
const MAX_TEXT_MESSAGE: usize = 1000;

/// Middleware: any error answer (4xx, 5xx) that is not JSON yet, such as the empty 405 of
/// axum's method router or a text/plain rejection from an extractor without a wrapper, gets
/// the [`ErrorBody`] shape with the same status and headers (`Allow` on a 405 stays).
pub async fn json_errors(req: Request, next: Next) -> Response {
    let method = req.method().clone();
    let path = req.uri().path().to_string();
    let res = next.run(req).await;
    let status = res.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return res;
    }
    let is_json = res
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if is_json {
        return res;
    }
    let (mut parts, body) = res.into_parts();
    let text = axum::body::to_bytes(body, MAX_TEXT_MESSAGE)
        .await
        .ok()
        .and_then(|b| String::from_utf8(b.to_vec()).ok())
        .map(|t| t.trim().to_string())
        .filter(|t| !t.is_empty());
    let err = match status {
        StatusCode::METHOD_NOT_ALLOWED => ApiError::method_not_allowed(&method, &path),
        StatusCode::NOT_FOUND => ApiError::NotFound(text.unwrap_or_else(|| "not found".into())),
        StatusCode::PAYLOAD_TOO_LARGE => ApiError::TooLarge(BODY_LIMIT),
        StatusCode::URI_TOO_LONG => ApiError::UriTooLong(URI_LIMIT),
        StatusCode::UNSUPPORTED_MEDIA_TYPE => {
            ApiError::UnsupportedMedia(text.unwrap_or_else(|| "unsupported content type".into()))
        }
        StatusCode::UNAUTHORIZED => ApiError::Unauthorized,
        StatusCode::FORBIDDEN => ApiError::Forbidden(text.unwrap_or_else(|| "forbidden".into())),
        StatusCode::CONFLICT => ApiError::Conflict(text.unwrap_or_else(|| "conflict".into())),
        StatusCode::UNPROCESSABLE_ENTITY => ApiError::Validation {
            message: text.unwrap_or_else(|| "invalid request".into()),
            field: None,
        },
        StatusCode::SERVICE_UNAVAILABLE => {
            ApiError::Unavailable(text.unwrap_or_else(|| "service unavailable".into()))
        }
        s if s.is_server_error() => ApiError::Internal(text.unwrap_or_else(|| s.to_string())),
        _ => ApiError::BadRequest {
            message: text.unwrap_or_else(|| status.to_string()),
            field: None,
        },
    };
    let mut out = err.into_response();
    // The rewritten answer keeps the original status (a 400-family code without a variant of
    // its own, such as 431, stays what it was) and headers such as `Allow`.
    *out.status_mut() = status;
    parts.headers.remove(header::CONTENT_TYPE);
    parts.headers.remove(header::CONTENT_LENGTH);
    for (k, v) in parts.headers.iter() {
        out.headers_mut().entry(k).or_insert(v.clone());
    }
    out.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn io_errors_are_classified_by_errno() {
        let full = sqlx::Error::Io(std::io::Error::from_raw_os_error(ENOSPC));
        assert_eq!(storage_cause(&full), StorageCause::Full);
        let e = ApiError::from_store(StoreError::Sql(full));
        assert_eq!(e.status_code(), StatusCode::INSUFFICIENT_STORAGE);
        assert!(e.to_string().contains("disk is full"), "{e}");
        let other = sqlx::Error::Io(std::io::Error::from_raw_os_error(5));
        assert_eq!(storage_cause(&other), StorageCause::Io);
        assert_eq!(
            ApiError::from_store(StoreError::Sql(other)).status_code(),
            StatusCode::SERVICE_UNAVAILABLE
        );
        assert_eq!(
            storage_cause(&sqlx::Error::PoolTimedOut),
            StorageCause::Busy
        );
        assert_eq!(
            ApiError::from_store(StoreError::NoScan(3)).status_code(),
            StatusCode::NOT_FOUND
        );
        assert_eq!(
            ApiError::from_store(StoreError::Sql(sqlx::Error::RowNotFound)).status_code(),
            StatusCode::INTERNAL_SERVER_ERROR
        );
    }

    #[test]
    fn json_syntax_errors_read_without_placeholder_paths() {
        assert_eq!(
            super::syntax_message(
                "Failed to parse the request body as JSON: plan.?: EOF while parsing a value at line 1 column 30"
            ),
            "request body is not valid JSON: EOF while parsing a value at line 1 column 30 (inside plan)"
        );
        assert_eq!(
            super::syntax_message(
                "Failed to parse the request body as JSON: ?: expected value at line 1 column 1"
            ),
            "request body is not valid JSON: expected value at line 1 column 1"
        );
        assert_eq!(
            super::syntax_message(
                "Failed to parse the request body as JSON: expected value at line 1 column 1"
            ),
            "request body is not valid JSON: expected value at line 1 column 1"
        );
    }
}
