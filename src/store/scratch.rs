//! Throw-away PostgreSQL databases for tests and benchmarks.
//!
//! `GONIO_TEST_POSTGRES` names a server (`postgres://user@127.0.0.1:54329/postgres`, what
//! `.ci/postgres` prints); each caller gets a fresh database of its own on it, so tests that
//! run in parallel never see each other's rows. Without the variable, PostgreSQL tests print
//! `SKIPPED` and pass, unless `REQUIRE_POSTGRES=1` says the server must be there (CI sets it),
//! in which case they fail.

use sqlx::Connection;
use std::sync::atomic::{AtomicU32, Ordering};

/// The environment variable that names the test server.
pub const SERVER_ENV: &str = "GONIO_TEST_POSTGRES";

/// The test server's URL, if one is configured.
pub fn server() -> Option<String> {
    std::env::var(SERVER_ENV)
        .ok()
        .filter(|s| !s.trim().is_empty())
}

/// Whether a missing server is a failure (`REQUIRE_POSTGRES=1`).
pub fn required() -> bool {
    std::env::var("REQUIRE_POSTGRES").is_ok_and(|v| v == "1")
}

/// The server for a test named `test`: `None` (after printing `SKIPPED`) when there is none and
/// none is required. Panics when one is required and missing: a test harness's way to fail.
pub fn server_for_test(test: &str) -> Option<String> {
    match server() {
        Some(s) => Some(s),
        None if required() => {
            panic!("{test}: REQUIRE_POSTGRES=1 but {SERVER_ENV} names no PostgreSQL server")
        }
        None => {
            eprintln!("SKIPPED {test}: no PostgreSQL server ({SERVER_ENV} is not set)");
            None
        }
    }
}

/// Creates an empty database on `server` and returns its URL. `hint` goes into the name (for
/// a reader of the server's list); the process id and a counter make it unique.
pub async fn create_database(server: &str, hint: &str) -> Result<String, sqlx::Error> {
    static N: AtomicU32 = AtomicU32::new(0);
    let clean: String = hint
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .take(30)
        .collect();
    let name = format!(
        "goniod_{}_{}_{clean}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    );
    let mut conn = sqlx::postgres::PgConnection::connect(server).await?;
    sqlx::query(sqlx::AssertSqlSafe(format!("CREATE DATABASE \"{name}\"")))
        .execute(&mut conn)
        .await?;
    conn.close().await?;
    Ok(with_database(server, &name))
}

/// `server`'s URL with its database replaced by `name`.
pub fn with_database(server: &str, name: &str) -> String {
    let (base, query) = match server.split_once('?') {
        Some((b, q)) => (b, Some(q)),
        None => (server, None),
    };
    // The path starts at the first '/' after the authority.
    let after_scheme = base.find("://").map_or(0, |i| i + 3);
    let root = match base[after_scheme..].find('/') {
        Some(i) => &base[..after_scheme + i],
        None => base,
    };
    match query {
        Some(q) => format!("{root}/{name}?{q}"),
        None => format!("{root}/{name}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn database_names_replace_the_path() {
        assert_eq!(
            with_database("postgres://u@h:5/postgres", "x"),
            "postgres://u@h:5/x"
        );
        assert_eq!(with_database("postgres://u@h:5", "x"), "postgres://u@h:5/x");
        assert_eq!(
            with_database("postgres://u@h/p?sslmode=disable", "x"),
            "postgres://u@h/x?sslmode=disable"
        );
    }
}
