//! Who may measure into a database: one owner at a time, across processes.
//!
//! A process that runs a scan engine (the daemon, `goniod scan run`) holds an exclusive
//! advisory lock on `<database>.owner` for as long as it runs, and writes who it is into that
//! file (pid, role, the daemon's address). A second process that would measure into the same
//! database fails to take the lock and is refused with the owner's description, so two engines
//! never commit segments of one scan. Read-only commands never take it.
//!
//! The lock is the kernel's (`flock`), so it ends with the process however that ends: a
//! killed daemon leaves a stale description in the file but no lock, and the next owner
//! simply overwrites it.
//!
//! Opening a database file is serialised the same way, on `<database>.lock`, held only while
//! the connections are made and the migrations run: SQLite takes no lock across the switch to
//! WAL and the first migration, and two processes creating one fresh file at once would
//! otherwise see `database is locked` or a half-made schema.

use serde::{Deserialize, Serialize};
use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why the owner lock could not be taken.
#[derive(Debug, Error)]
pub enum OwnerError {
    #[error("database {path} is in use by {owner}; a second process may not measure into it")]
    Owned { path: PathBuf, owner: Owner },
    #[error("lock file {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// The process that measures into a database, as written into its owner file.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Owner {
    pub pid: u32,
    /// `daemon` or `cli`.
    pub role: String,
    /// The daemon's API address (`http://127.0.0.1:8080`) when it serves one.
    #[serde(default)]
    pub address: Option<String>,
}

impl std::fmt::Display for Owner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let what = if self.role == "daemon" {
            "goniod daemon"
        } else {
            "goniod"
        };
        write!(f, "{what} pid {}", self.pid)?;
        if let Some(a) = &self.address {
            write!(f, " at {a}")?;
        }
        Ok(())
    }
}

/// The held lock; dropping it (or the process ending) releases it.
#[derive(Debug)]
pub struct OwnerLock {
    file: File,
    path: PathBuf,
}

/// `<database>.<suffix>` beside the database file.
fn sidecar(db: &Path, suffix: &str) -> PathBuf {
    let mut name = db.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(".");
    name.push(suffix);
    db.with_file_name(name)
}

fn open_rw(path: &Path) -> Result<File, OwnerError> {
    OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .map_err(|source| OwnerError::Io {
            path: path.to_path_buf(),
            source,
        })
}

impl OwnerLock {
    /// Takes the owner lock of database `db` for `me`, or names the process that holds it.
    pub fn acquire(db: &Path, me: &Owner) -> Result<OwnerLock, OwnerError> {
        let path = sidecar(db, "owner");
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| OwnerError::Io {
                path: path.clone(),
                source,
            })?;
        }
        let mut file = open_rw(&path)?;
        // A probe by `current_owner` holds the lock for an instant: look again a few times
        // before naming an owner.
        let mut tries = 0;
        let locked = loop {
            match file.try_lock() {
                Err(TryLockError::WouldBlock) if tries < 10 => {
                    tries += 1;
                    std::thread::sleep(std::time::Duration::from_millis(50));
                }
                r => break r,
            }
        };
        match locked {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let owner = read_owner(&mut file).unwrap_or(Owner {
                    pid: 0,
                    role: "unknown".into(),
                    address: None,
                });
                return Err(OwnerError::Owned {
                    path: db.to_path_buf(),
                    owner,
                });
            }
            Err(TryLockError::Error(source)) => return Err(OwnerError::Io { path, source }),
        }
        let text = serde_json::to_string(me).unwrap_or_default();
        let io = |source| OwnerError::Io {
            path: path.clone(),
            source,
        };
        file.set_len(0).map_err(io)?;
        file.seek(SeekFrom::Start(0)).map_err(io)?;
        file.write_all(text.as_bytes()).map_err(io)?;
        file.flush().map_err(io)?;
        Ok(OwnerLock { file, path })
    }

    /// Records the daemon's address once it listens (the port may be chosen by the OS).
    pub fn set_address(&mut self, address: &str) -> Result<(), OwnerError> {
        let mut me = read_owner(&mut self.file).unwrap_or(Owner {
            pid: std::process::id(),
            role: "daemon".into(),
            address: None,
        });
        me.address = Some(address.to_string());
        let text = serde_json::to_string(&me).unwrap_or_default();
        let path = self.path.clone();
        let io = |source| OwnerError::Io {
            path: path.clone(),
            source,
        };
        self.file.set_len(0).map_err(io)?;
        self.file.seek(SeekFrom::Start(0)).map_err(io)?;
        self.file.write_all(text.as_bytes()).map_err(io)?;
        self.file.flush().map_err(io)
    }
}

fn read_owner(file: &mut File) -> Option<Owner> {
    let mut text = String::new();
    file.seek(SeekFrom::Start(0)).ok()?;
    file.read_to_string(&mut text).ok()?;
    serde_json::from_str(&text).ok()
}

/// The process measuring into `db` right now, if any (without taking anything).
pub fn current_owner(db: &Path) -> Option<Owner> {
    let path = sidecar(db, "owner");
    let mut file = OpenOptions::new().read(true).write(true).open(path).ok()?;
    match file.try_lock_shared() {
        // Nobody holds it: whatever the file says is stale.
        Ok(()) => None,
        Err(TryLockError::WouldBlock) => read_owner(&mut file).or(Some(Owner {
            pid: 0,
            role: "unknown".into(),
            address: None,
        })),
        Err(TryLockError::Error(_)) => None,
    }
}

/// Held while a database file is opened and migrated; see the module doc.
pub(crate) struct OpenLock(#[allow(dead_code)] File);

impl OpenLock {
    /// Waits (blocking the calling thread) for the open lock of `db`.
    pub(crate) fn wait(db: &Path) -> std::io::Result<OpenLock> {
        let path = sidecar(db, "lock");
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)?;
        file.lock()?;
        Ok(OpenLock(file))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn me(role: &str) -> Owner {
        Owner {
            pid: std::process::id(),
            role: role.into(),
            address: None,
        }
    }

    #[test]
    fn second_owner_is_refused_with_the_first_named() {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("g.db");
        let mut first = OwnerLock::acquire(&db, &me("daemon")).unwrap();
        first.set_address("http://127.0.0.1:9").unwrap();
        let err = OwnerLock::acquire(&db, &me("cli")).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("goniod daemon pid"), "{text}");
        assert!(text.contains("http://127.0.0.1:9"), "{text}");
        assert_eq!(
            current_owner(&db).and_then(|o| o.address).as_deref(),
            Some("http://127.0.0.1:9")
        );
        drop(first);
        // Released with the handle: the stale description does not count.
        assert_eq!(current_owner(&db), None);
        let again = OwnerLock::acquire(&db, &me("cli")).unwrap();
        assert_eq!(current_owner(&db).map(|o| o.role).as_deref(), Some("cli"));
        drop(again);
    }
}
