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

/// The database a test's daemon (and the test itself) uses.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum TestDb {
    /// The daemon's default SQLite file, `data/goniod.db` in its working directory.
    Sqlite,
    /// A fresh database of the test's own on the PostgreSQL test server (`store::scratch`).
    Postgres(String),
}

impl TestDb {
    /// A fresh PostgreSQL database for test `test`, or `None` after printing `SKIPPED` when no
    /// server is configured (a failure under `REQUIRE_POSTGRES=1`).
    pub fn postgres(test: &str) -> Option<TestDb> {
        let server = goniod::store::scratch::server_for_test(test)?;
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("runtime");
        let url = rt
            .block_on(goniod::store::scratch::create_database(&server, test))
            .expect("create a PostgreSQL test database");
        Some(TestDb::Postgres(url))
    }

    /// "sqlite" or "postgres", for messages.
    pub fn name(&self) -> &'static str {
        match self {
            TestDb::Sqlite => "sqlite",
            TestDb::Postgres(_) => "postgres",
        }
    }

    /// Where the database is for a daemon working in `dir`: the SQLite file's path or the
    /// server's URL (what `GONIOD_DATABASE`, `--database` and `Store::open` take).
    pub fn locator(&self, dir: &Path) -> String {
        match self {
            TestDb::Sqlite => dir.join("data/goniod.db").to_string_lossy().into_owned(),
            TestDb::Postgres(url) => url.clone(),
        }
    }

    /// Opens the store a daemon working in `dir` uses.
    pub async fn open(&self, dir: &Path) -> goniod::store::Store {
        goniod::store::Store::open(self.locator(dir))
            .await
            .unwrap_or_else(|e| panic!("open the {} test database: {e}", self.name()))
    }
}

/// A `goniod serve` process on a loopback port chosen by the OS, in its own working directory.
/// It is killed when dropped.
pub struct Daemon {
    pub child: std::process::Child,
    pub base: String,
    pub dir: tempfile::TempDir,
    /// The database it serves.
    pub db: TestDb,
}

impl Daemon {
    /// Starts the daemon with extra `GONIOD_*` variables and waits (bounded) for its
    /// `listening on http://ADDR` line.
    pub fn start(env: &[(&str, &str)]) -> Daemon {
        Self::start_on(&TestDb::Sqlite, env)
    }

    /// As [`Daemon::start`], on database `db`.
    pub fn start_on(db: &TestDb, env: &[(&str, &str)]) -> Daemon {
        Self::start_in_on(tempdir(), db, env)
    }

    /// As [`Daemon::start`], in an existing directory (to restart on the same database).
    pub fn start_in(dir: tempfile::TempDir, env: &[(&str, &str)]) -> Daemon {
        Self::start_in_on(dir, &TestDb::Sqlite, env)
    }

    /// As [`Daemon::start_in`], on database `db`.
    pub fn start_in_on(dir: tempfile::TempDir, db: &TestDb, env: &[(&str, &str)]) -> Daemon {
        use std::io::BufRead;
        let mut cmd = Command::new(goniod_bin());
        cmd.arg("serve")
            .current_dir(dir.path())
            .env("GONIOD_LISTEN", "127.0.0.1:0")
            .env("GONIOD_DEVICE__SPEED", "1000")
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::inherit());
        if let TestDb::Postgres(url) = db {
            cmd.env("GONIOD_DATABASE", url);
        }
        for (k, v) in env {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().expect("spawn goniod serve");
        let stdout = child.stdout.take().expect("stdout");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut r = std::io::BufReader::new(stdout);
            let mut line = String::new();
            loop {
                line.clear();
                match r.read_line(&mut line) {
                    Ok(0) | Err(_) => break,
                    Ok(_) => {
                        if let Some(a) = line.trim().strip_prefix("listening on ") {
                            let _ = tx.send(a.to_string());
                        }
                    }
                }
            }
        });
        let base = match rx.recv_timeout(std::time::Duration::from_secs(60)) {
            Ok(b) => b,
            Err(_) => {
                let _ = child.kill();
                panic!("goniod serve did not report its address within 60 s");
            }
        };
        Daemon {
            child,
            base,
            dir,
            db: db.clone(),
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
    }

    /// Where its database is (see [`TestDb::locator`]).
    pub fn database(&self) -> String {
        self.db.locator(self.dir.path())
    }

    /// Opens the store it serves, beside it.
    pub async fn store(&self) -> goniod::store::Store {
        self.db.open(self.dir.path()).await
    }

    /// Stops the process with SIGKILL and hands back its directory (database kept).
    pub fn kill9(mut self) -> tempfile::TempDir {
        let _ = self.child.kill();
        let _ = self.child.wait();
        std::mem::replace(&mut self.dir, tempdir())
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Asserts that a JSON text prints its numbers for people, as `report::numbers::tidy_json`
/// leaves them: no number outside a string has more than nine significant digits (angles at
/// 0.001 degree have fewer). Read from the text itself, because parsing it back with
/// serde_json may move a number by one unit in the last place.
pub fn assert_numbers_for_people(json: &str) {
    let mut in_string = false;
    let mut escaped = false;
    let mut token = String::new();
    let check = |t: &str| {
        let mantissa = t.split(['e', 'E']).next().unwrap_or("");
        if !mantissa.contains('.') {
            return; // integers are exact
        }
        let digits: String = mantissa.chars().filter(|c| c.is_ascii_digit()).collect();
        let significant = digits.trim_start_matches('0').trim_end_matches('0');
        assert!(
            significant.len() <= 9,
            "{t} has {} significant digits in {json}",
            significant.len()
        );
    };
    for c in json.chars() {
        if in_string {
            match (escaped, c) {
                (true, _) => escaped = false,
                (false, '\\') => escaped = true,
                (false, '"') => in_string = false,
                _ => {}
            }
            continue;
        }
        if c.is_ascii_digit() || matches!(c, '.' | 'e' | 'E' | '+' | '-') {
            token.push(c);
            continue;
        }
        if !token.is_empty() {
            check(&token);
            token.clear();
        }
        in_string = c == '"';
    }
    if !token.is_empty() {
        check(&token);
    }
}
