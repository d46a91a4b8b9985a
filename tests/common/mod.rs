//! Helpers shared by the integration tests: finding RADIANCE and the shared test data.
//!
//! Interop tests need RADIANCE (the `pyradiance` wheel in a venv) and sometimes
//! `../shared/data`. Where either is missing they print a visible `SKIPPED` line and return;
//! with `REQUIRE_RADIANCE=1` (set by `.ci/run`) they fail instead.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// Where RADIANCE's binaries, library files and Python live.
#[derive(Clone, Debug)]
pub struct Radiance {
    pub python: PathBuf,
    pub bin: PathBuf,
    pub lib: PathBuf,
}

impl Radiance {
    /// A command for RADIANCE tool `name` with PATH and RAYPATH set.
    pub fn cmd(&self, name: &str) -> Command {
        let mut c = Command::new(self.bin.join(name));
        let path = std::env::var("PATH").unwrap_or_default();
        c.env("PATH", format!("{}:{}", self.bin.display(), path));
        c.env("RAYPATH", format!(".:{}", self.lib.display()));
        c
    }

    /// A `python` command in RADIANCE's venv, with PATH and RAYPATH set.
    pub fn python(&self) -> Command {
        let mut c = Command::new(&self.python);
        let path = std::env::var("PATH").unwrap_or_default();
        c.env("PATH", format!("{}:{}", self.bin.display(), path));
        c.env("RAYPATH", format!(".:{}", self.lib.display()));
        c
    }
}

fn required() -> bool {
    std::env::var("REQUIRE_RADIANCE")
        .map(|v| v == "1")
        .unwrap_or(false)
}

/// Reports a missing prerequisite: a visible skip, or a failure under `REQUIRE_RADIANCE=1`.
pub fn skip_or_fail(test: &str, why: &str) {
    if required() {
        panic!("{test}: REQUIRE_RADIANCE=1 but {why}");
    }
    eprintln!("SKIPPED {test}: {why}");
    println!("SKIPPED {test}: {why}");
}

fn venv_candidates() -> Vec<PathBuf> {
    let mut v = Vec::new();
    if let Ok(p) = std::env::var("GONIO_RADIANCE_VENV") {
        v.push(PathBuf::from(p));
    }
    if let Ok(t) = std::env::var("CARGO_TARGET_DIR") {
        v.push(Path::new(&t).join("venv"));
    }
    v.push(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("target")
            .join("venv"),
    );
    v
}

/// Finds RADIANCE, or reports the skip (returns `None`) / fails under `REQUIRE_RADIANCE=1`.
pub fn radiance(test: &str) -> Option<Radiance> {
    for venv in venv_candidates() {
        let python = venv.join("bin").join("python");
        if !python.exists() {
            continue;
        }
        let Ok(site) = std::fs::read_dir(venv.join("lib")) else {
            continue;
        };
        for entry in site.flatten() {
            let pkg = entry.path().join("site-packages").join("pyradiance");
            if pkg.join("bin").join("rcalc").exists() {
                return Some(Radiance {
                    python,
                    bin: pkg.join("bin"),
                    lib: pkg.join("lib"),
                });
            }
        }
    }
    skip_or_fail(
        test,
        "RADIANCE (pyradiance 1.3.1) not found; run .ci/run or set GONIO_RADIANCE_VENV",
    );
    None
}

/// The shared XML test data directory (`../shared/data/xml`), or a skip/failure.
pub fn shared_xml(test: &str) -> Option<PathBuf> {
    let dir = std::env::var("GONIO_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|_| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"))
        .join("xml");
    if dir.is_dir() {
        Some(dir)
    } else {
        skip_or_fail(
            test,
            &format!("shared test data not found at {}", dir.display()),
        );
        None
    }
}

/// A fresh temporary directory under the target dir (kept small; removed by the OS or `cargo clean`).
pub fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("temporary directory")
}

/// Path to a workspace binary built by cargo for this test run.
pub fn goniod_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_goniod"))
}
