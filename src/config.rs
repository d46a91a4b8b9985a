//! Daemon configuration (shell layer): defaults compiled in, then a `--config` file, then
//! `GONIOD_*` environment variables, each overriding the one before key by key.
//!
//! Every key is checked at start-up: an unknown key, a wrong type or an unsafe combination
//! (a non-loopback listen address without a token) is an error that names the key.

use figment::providers::{Env, Format, Toml};
use figment::Figment;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The default configuration file, compiled into the binary.
pub const DEFAULT_TOML: &str = include_str!("../config/default.toml");

/// Why the configuration was refused.
#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("configuration: {0}")]
    Figment(Box<figment::Error>),
    #[error("configuration file {0}: not found")]
    Missing(PathBuf),
    #[error("configuration key `{key}`: {message}")]
    Invalid { key: String, message: String },
}

/// How goniod reaches its instrument.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeviceKind {
    Simulated,
    Serial,
    Tcp,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceConfig {
    pub kind: DeviceKind,
    /// Simulated material preset name or material file.
    pub material: String,
    pub seed: u64,
    /// Simulated clock factor.
    pub speed: f64,
    /// Serial port path.
    pub port: String,
    pub baud: u32,
    /// TCP address of a device server.
    pub address: String,
    /// This instrument's name in the database. Every scan records it, and a daemon resumes and
    /// measures only its own instrument's scans, so several daemons (one per instrument) can
    /// share one PostgreSQL database.
    #[serde(default = "default_instrument")]
    pub instrument: String,
}

fn default_instrument() -> String {
    "pgII".to_string()
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobsConfig {
    pub workers: usize,
    /// Seconds a worker's claim on a job lasts without a heartbeat; after a crash the job is
    /// requeued once it has expired.
    pub lease_s: f64,
    /// Runs of a job before it fails for good (retries back off exponentially).
    pub max_attempts: i64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApiConfig {
    pub token: String,
    /// Seconds SIGTERM (or Ctrl-C) may take: SSE streams close, the running scan pauses,
    /// jobs go back to the queue, and the process exits within this bound whatever clients do.
    pub shutdown_s: f64,
    /// Host names (optionally `name:port`) the API answers besides its `listen` address, e.g.
    /// the name a reverse proxy or a lab DNS entry gives it. Any other `Host` header is refused.
    #[serde(default)]
    pub allowed_hosts: Vec<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AcquisitionConfig {
    /// What a scan the previous process left unfinished does at start-up: `ask` (wait paused
    /// for the operator) or `auto` (resume from the last checkpoint).
    pub resume: crate::acquisition::engine::ResumePolicy,
    /// Measured segments the run engine holds in memory while the database does not take
    /// writes (PostgreSQL restarting, a full disk); the scan keeps measuring until this many
    /// are held, then it is suspended until the database takes them.
    #[serde(default = "default_outage_segments")]
    pub outage_segments: usize,
    /// The same bound in MiB of held samples.
    #[serde(default = "default_outage_mib")]
    pub outage_mib: f64,
}

fn default_outage_segments() -> usize {
    200
}

fn default_outage_mib() -> f64 {
    64.0
}

/// Log output style.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    Human,
    Json,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogConfig {
    /// `human` (plain text, coloured only on a terminal) or `json` (one object per line).
    pub format: LogFormat,
}

/// The whole configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub listen: SocketAddr,
    pub database: PathBuf,
    /// Deprecated spelling of `[log] format`; when set it wins, with a warning at start-up.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log_format: Option<LogFormat>,
    pub log: LogConfig,
    pub device: DeviceConfig,
    pub jobs: JobsConfig,
    pub api: ApiConfig,
    pub acquisition: AcquisitionConfig,
}

impl Config {
    /// Defaults, then `file` (if given), then the process environment.
    pub fn load(file: Option<&Path>) -> Result<Config, ConfigError> {
        Self::load_with_env(file, Env::prefixed("GONIOD_").split("__"))
    }

    /// As [`Config::load`] with an explicit environment provider (for tests).
    pub fn load_with_env(file: Option<&Path>, env: Env) -> Result<Config, ConfigError> {
        let mut fig = Figment::from(Toml::string(DEFAULT_TOML));
        if let Some(f) = file {
            if !f.exists() {
                return Err(ConfigError::Missing(f.to_path_buf()));
            }
            fig = fig.merge(Toml::file(f));
        }
        let cfg: Config = fig
            .merge(env)
            .extract()
            .map_err(|e| ConfigError::Figment(Box::new(e)))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks value ranges and safety rules that types alone cannot express: a flat list of
    /// independent checks, one per key, in the order their errors are reported.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key: &str, message: String| {
            Err(ConfigError::Invalid {
                key: key.to_string(),
                message,
            })
        };
        if !self.listen.ip().is_loopback() && self.api.token.is_empty() {
            return bad(
                "listen",
                format!(
                    "{} is not a loopback address; set api.token (GONIOD_API__TOKEN) to expose the API",
                    self.listen
                ),
            );
        }
        if !(self.device.speed.is_finite() && self.device.speed > 0.0) {
            return bad(
                "device.speed",
                format!("must be > 0, got {}", self.device.speed),
            );
        }
        if self.jobs.workers > 64 {
            return bad(
                "jobs.workers",
                format!(
                    "must be 0..=64 (0: this daemon fits nothing, `goniod worker` processes do), got {}",
                    self.jobs.workers
                ),
            );
        }
        let name = &self.device.instrument;
        if name.trim().is_empty() || name.len() > 64 || name.chars().any(|c| c.is_control()) {
            return bad(
                "device.instrument",
                format!("must be 1 to 64 printable characters, got {name:?}"),
            );
        }
        if !(1..=100_000).contains(&self.acquisition.outage_segments) {
            return bad(
                "acquisition.outage_segments",
                format!(
                    "must be 1..=100000, got {}",
                    self.acquisition.outage_segments
                ),
            );
        }
        let mib = self.acquisition.outage_mib;
        if !(mib.is_finite() && (0.1..=65536.0).contains(&mib)) {
            return bad(
                "acquisition.outage_mib",
                format!("must be 0.1 to 65536 MiB, got {mib}"),
            );
        }
        if !(self.jobs.lease_s.is_finite() && self.jobs.lease_s >= 1.0) {
            return bad(
                "jobs.lease_s",
                format!("must be >= 1 second, got {}", self.jobs.lease_s),
            );
        }
        if !(1..=100).contains(&self.jobs.max_attempts) {
            return bad(
                "jobs.max_attempts",
                format!("must be 1..=100, got {}", self.jobs.max_attempts),
            );
        }
        if !(self.api.shutdown_s.is_finite() && (1.0..=600.0).contains(&self.api.shutdown_s)) {
            return bad(
                "api.shutdown_s",
                format!("must be 1..=600 seconds, got {}", self.api.shutdown_s),
            );
        }
        for (i, h) in self.api.allowed_hosts.iter().enumerate() {
            let h = h.trim();
            if h.is_empty() || h.contains(['/', ' ', '@']) || h.contains("://") {
                return bad(
                    &format!("api.allowed_hosts[{i}]"),
                    format!("must be a host name or name:port, got {h:?}"),
                );
            }
        }
        if self.device.baud == 0 {
            return bad("device.baud", "must be > 0".into());
        }
        if self.database.as_os_str().is_empty() {
            return bad("database", "must not be empty".into());
        }
        if self.device.kind == DeviceKind::Simulated && self.device.material.trim().is_empty() {
            return bad(
                "device.material",
                "must name a material preset or file".into(),
            );
        }
        Ok(())
    }

    /// The log format in effect, and a warning to log when it came from the deprecated
    /// top-level `log_format` key.
    pub fn effective_log_format(&self) -> (LogFormat, Option<String>) {
        match self.log_format {
            Some(f) => (
                f,
                Some("configuration key `log_format` is deprecated; use `[log] format`".into()),
            ),
            None => (self.log.format, None),
        }
    }

    /// A stable hash of the effective configuration (token excluded), for scan provenance.
    pub fn provenance_hash(&self) -> String {
        let mut c = self.clone();
        c.api.token = String::new();
        let text = serde_json::to_string(&c).unwrap_or_default();
        // FNV-1a 64: small, stable across builds and platforms.
        format!("{:016x}", crate::rng::fnv1a(text.as_bytes()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Figment reads the real environment; each test uses its own prefix so tests cannot race.
    fn env(prefix: &str, vars: &[(&str, &str)]) -> Env {
        for (k, v) in vars {
            std::env::set_var(format!("{prefix}{k}"), v);
        }
        Env::prefixed(prefix).split("__")
    }

    #[test]
    fn defaults_are_valid() {
        let c = Config::load_with_env(None, Env::prefixed("GONIOD_NOTHING_SET_")).unwrap();
        assert_eq!(c.listen.to_string(), "127.0.0.1:8080");
        assert_eq!(c.device.kind, DeviceKind::Simulated);
        assert_eq!(c.device.material, "frosted-glass");
        assert_eq!(c.jobs.workers, 2);
        assert!(c.api.token.is_empty());
    }

    #[test]
    fn environment_overrides_nested_keys() {
        let e = env(
            "GONIODT1_",
            &[("LISTEN", "127.0.0.1:0"), ("DEVICE__SPEED", "1000")],
        );
        let c = Config::load_with_env(None, e).unwrap();
        assert_eq!(c.listen.port(), 0);
        assert_eq!(c.device.speed, 1000.0);
    }

    #[test]
    fn errors_name_the_key() {
        let e = env("GONIODT2_", &[("DEVICE__SEED", "abc")]);
        let msg = Config::load_with_env(None, e).unwrap_err().to_string();
        assert!(msg.to_lowercase().contains("device.seed"), "{msg}");
        let e = env("GONIODT3_", &[("JOBS__WORKERS", "65")]);
        let msg = Config::load_with_env(None, e).unwrap_err().to_string();
        assert!(msg.contains("jobs.workers"), "{msg}");
    }

    #[test]
    fn non_loopback_needs_a_token() {
        let e = env("GONIODT4_", &[("LISTEN", "0.0.0.0:8080")]);
        let msg = Config::load_with_env(None, e).unwrap_err().to_string();
        assert!(msg.contains("listen") && msg.contains("token"), "{msg}");
    }

    #[test]
    fn log_format_has_a_section_and_a_deprecated_alias() {
        let c = Config::load_with_env(None, Env::prefixed("GONIOD_NOTHING_SET_")).unwrap();
        assert_eq!(c.effective_log_format(), (LogFormat::Human, None));
        let e = env("GONIODT5_", &[("LOG__FORMAT", "json")]);
        let c = Config::load_with_env(None, e).unwrap();
        assert_eq!(c.effective_log_format(), (LogFormat::Json, None));
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("c.toml");
        std::fs::write(&f, "log_format = \"json\"\n").unwrap();
        let c = Config::load_with_env(Some(&f), Env::prefixed("GONIOD_NOTHING_SET_")).unwrap();
        let (format, warning) = c.effective_log_format();
        assert_eq!(format, LogFormat::Json);
        assert!(warning.unwrap().contains("[log] format"));
    }

    #[test]
    fn allowed_hosts_are_checked() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("c.toml");
        std::fs::write(
            &f,
            "[api]\nallowed_hosts = [\"gonio.lab\", \"proxy:443\"]\n",
        )
        .unwrap();
        let c = Config::load_with_env(Some(&f), Env::prefixed("GONIOD_NOTHING_SET_")).unwrap();
        assert_eq!(c.api.allowed_hosts, ["gonio.lab", "proxy:443"]);
        std::fs::write(&f, "[api]\nallowed_hosts = [\"ok\", \"http://x\"]\n").unwrap();
        let msg = Config::load_with_env(Some(&f), Env::prefixed("GONIOD_NOTHING_SET_"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("api.allowed_hosts[1]"), "{msg}");
    }

    #[test]
    fn unknown_keys_in_a_file_are_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("c.toml");
        std::fs::write(&f, "[device]\nkindd = \"serial\"\n").unwrap();
        let msg = Config::load_with_env(Some(&f), Env::prefixed("GONIOD_NOTHING_SET_"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("kindd"), "{msg}");
        assert!(
            Config::load_with_env(Some(&dir.path().join("nope.toml")), Env::prefixed("X_"))
                .is_err()
        );
    }
}
