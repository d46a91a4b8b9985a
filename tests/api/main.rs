//! The daemon and its HTTP API: a real `goniod serve` on loopback (or the router in process), the
//! store under concurrent writers, the console in a browser.
//!
//! One test binary for the area (linking one executable instead of one per file); each
//! module below was a test file of its own, and its tests keep their names under the module
//! (`cargo test --test api MODULE::`).

#[path = "../common/mod.rs"]
mod common;
#[path = "../raw_support/mod.rs"]
mod raw_support;

/// Runs a test on every database the tests can reach: `on_both_databases!(name);` beside
/// `fn name(db: common::TestDb)` makes the tests `name::sqlite` and `name::postgres`, each
/// calling `name` with its database. Without a PostgreSQL server the second prints `SKIPPED`
/// (and fails under `REQUIRE_POSTGRES=1`).
macro_rules! on_both_databases {
    ($($name:ident),+ $(,)?) => {
        $(
            mod $name {
                #[test]
                fn sqlite() {
                    super::$name(crate::common::TestDb::Sqlite);
                }

                #[test]
                fn postgres() {
                    if let Some(db) = crate::common::TestDb::postgres(stringify!($name)) {
                        super::$name(db);
                    }
                }
            }
        )+
    };
}

mod console_browser;
mod daemon;
mod daemon_safety;
mod duration_model;
mod guard;
mod inprocess;
mod job_progress;
mod plan_errors;
mod postgres;
mod raw_api;
mod readme_commands;
mod service;
mod store_concurrency;
