//! The two databases behind one store, and the few places their SQL differs.
//!
//! Every query is written once, in the subset SQLite and PostgreSQL share, with numbered
//! parameters (`$1`, which sqlx's SQLite driver reads as `?1`) and three marks for what each
//! database spells its own way:
//!
//! - `{now}`: the database's clock as UTC ISO-8601 text with milliseconds, the form every
//!   timestamp column holds (`strftime(...)` on SQLite, `goniod_now()`, defined by the
//!   PostgreSQL migration, there);
//! - `{after:$N}`: the same clock `$N` seconds later (job leases and back-off): one clock, the
//!   database's, whichever host asks;
//! - `{skip_locked}`: `FOR UPDATE SKIP LOCKED` on PostgreSQL, nothing on SQLite, where the
//!   write transaction (`BEGIN IMMEDIATE`) already serialises every claim.
//!
//! [`Backend::sql`] expands the marks; the text is small and the expansion is cached per query
//! by sqlx's statement cache (the expanded text is the key), so it costs nothing measurable
//! beside a round trip.

use std::borrow::Cow;

/// Which database a store talks to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    Sqlite,
    Postgres,
}

const SQLITE_NOW: &str = "strftime('%Y-%m-%dT%H:%M:%fZ', 'now')";

impl Backend {
    /// The query text for this database (see the module doc for the marks).
    pub fn sql(self, text: &'static str) -> Cow<'static, str> {
        if !text.contains('{') {
            return Cow::Borrowed(text);
        }
        Cow::Owned(self.expand(text))
    }

    /// As [`Backend::sql`], for a query assembled at run time.
    pub fn sql_owned(self, text: String) -> String {
        if !text.contains('{') {
            return text;
        }
        self.expand(&text)
    }

    fn expand(self, text: &str) -> String {
        let mut out = String::with_capacity(text.len() + 64);
        let mut rest = text;
        while let Some(start) = rest.find('{') {
            out.push_str(&rest[..start]);
            let after = &rest[start + 1..];
            let Some(end) = after.find('}') else {
                out.push_str(&rest[start..]);
                rest = "";
                break;
            };
            let mark = &after[..end];
            match (self, mark) {
                (Backend::Sqlite, "now") => out.push_str(SQLITE_NOW),
                (Backend::Postgres, "now") => out.push_str("goniod_now()"),
                (Backend::Sqlite, "skip_locked") => {}
                (Backend::Postgres, "skip_locked") => out.push_str("FOR UPDATE SKIP LOCKED"),
                (_, m) if m.starts_with("after:") => {
                    let p = &m["after:".len()..];
                    match self {
                        Backend::Sqlite => {
                            out.push_str(
                                "strftime('%Y-%m-%dT%H:%M:%fZ', 'now', printf('%+f seconds', ",
                            );
                            out.push_str(p);
                            out.push_str("))");
                        }
                        Backend::Postgres => {
                            out.push_str("goniod_after(CAST(");
                            out.push_str(p);
                            out.push_str(" AS DOUBLE PRECISION))");
                        }
                    }
                }
                // Not a mark (a JSON literal in a query, say): kept as written.
                _ => {
                    out.push('{');
                    out.push_str(mark);
                    out.push('}');
                }
            }
            rest = &after[end + 1..];
        }
        out.push_str(rest);
        out
    }

    /// The statement that opens a write transaction: SQLite takes its write lock at once
    /// (a deferred transaction that upgrades later gets `SQLITE_BUSY` without waiting);
    /// PostgreSQL locks rows as it goes.
    pub fn begin_write(self) -> &'static str {
        match self {
            Backend::Sqlite => "BEGIN IMMEDIATE",
            Backend::Postgres => "BEGIN",
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Backend::Sqlite => "sqlite",
            Backend::Postgres => "postgres",
        }
    }
}

/// Where a database is, as the configuration, a command line or a URL names it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Locator {
    /// An SQLite file (a plain path, `sqlite://path` or `sqlite:path`).
    Sqlite(std::path::PathBuf),
    /// A PostgreSQL server (`postgres://user@host:port/db` or `postgresql://...`).
    Postgres(String),
}

impl Locator {
    pub fn parse(text: &str) -> Locator {
        if text.starts_with("postgres://") || text.starts_with("postgresql://") {
            return Locator::Postgres(text.to_string());
        }
        let path = text
            .strip_prefix("sqlite://")
            .or_else(|| text.strip_prefix("sqlite:"))
            .unwrap_or(text);
        let path = path.split('?').next().unwrap_or(path);
        Locator::Sqlite(std::path::PathBuf::from(path))
    }

    pub fn from_path(p: &std::path::Path) -> Locator {
        Locator::parse(&p.to_string_lossy())
    }

    pub fn backend(&self) -> Backend {
        match self {
            Locator::Sqlite(_) => Backend::Sqlite,
            Locator::Postgres(_) => Backend::Postgres,
        }
    }

    /// For messages and logs: a PostgreSQL URL without its password.
    pub fn display(&self) -> String {
        match self {
            Locator::Sqlite(p) => p.display().to_string(),
            Locator::Postgres(u) => redact(u),
        }
    }
}

/// A URL with any password replaced by `***`.
pub fn redact(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_string();
    };
    let (auth, host) = match rest.rsplit_once('@') {
        Some((a, h)) => (a, h),
        None => return url.to_string(),
    };
    match auth.split_once(':') {
        Some((user, _)) => format!("{scheme}://{user}:***@{host}"),
        None => url.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn marks_expand_per_backend() {
        let q = "UPDATE jobs SET updated_at = {now}, lease_expires_at = {after:$2} WHERE id = (SELECT id FROM jobs LIMIT 1 {skip_locked})";
        let s = Backend::Sqlite.sql(q);
        assert_eq!(
            s,
            "UPDATE jobs SET updated_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now'), lease_expires_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now', printf('%+f seconds', $2)) WHERE id = (SELECT id FROM jobs LIMIT 1 )"
        );
        let p = Backend::Postgres.sql(q);
        assert_eq!(
            p,
            "UPDATE jobs SET updated_at = goniod_now(), lease_expires_at = goniod_after(CAST($2 AS DOUBLE PRECISION)) WHERE id = (SELECT id FROM jobs LIMIT 1 FOR UPDATE SKIP LOCKED)"
        );
        assert!(matches!(Backend::Sqlite.sql("SELECT 1"), Cow::Borrowed(_)));
        assert_eq!(Backend::Sqlite.sql("SELECT '{x}'"), "SELECT '{x}'");
    }

    #[test]
    fn locators_read_paths_and_urls() {
        assert_eq!(
            Locator::parse("data/goniod.db"),
            Locator::Sqlite("data/goniod.db".into())
        );
        assert_eq!(
            Locator::parse("sqlite://data/g.db?mode=rwc"),
            Locator::Sqlite("data/g.db".into())
        );
        assert_eq!(
            Locator::parse("postgres://u:secret@h:5432/lab").backend(),
            Backend::Postgres
        );
        assert_eq!(
            Locator::parse("postgres://u:secret@h:5432/lab").display(),
            "postgres://u:***@h:5432/lab"
        );
        assert_eq!(redact("postgres://u@h/lab"), "postgres://u@h/lab");
    }
}
