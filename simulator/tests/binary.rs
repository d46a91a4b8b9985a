//! The `gonio-sim` binary as goniod starts it: it announces its pseudo-terminal on the first
//! line of stdout, and refuses a material it does not know with a clear error.
//!
//! (Having an integration test here also makes `cargo test --workspace` build the binary,
//! which the root package's hardware-in-the-loop tests spawn.)

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

#[test]
fn announces_its_pty() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_gonio-sim"))
        .args(["--material", "clear-glass", "--seed", "3"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn gonio-sim");
    let out = child.stdout.take().expect("stdout");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = BufReader::new(out).read_line(&mut line);
        let _ = tx.send(line);
    });
    let line = rx.recv_timeout(Duration::from_secs(20)).unwrap_or_default();
    let _ = child.kill();
    let _ = child.wait();
    let path = line
        .trim()
        .strip_prefix("pty ")
        .unwrap_or_else(|| panic!("first line {line:?}"));
    assert!(path.starts_with("/dev/"), "{path}");
}

#[test]
fn unknown_material_is_an_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_gonio-sim"))
        .args(["--material", "no-such-material"])
        .output()
        .expect("run gonio-sim");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no-such-material"), "{err}");
}

/// A simulator whose parent dies (a daemon killed with `kill -9`) must not run on forever:
/// it holds both ends of its pty, so nothing else would ever end it.
#[test]
fn exits_when_its_parent_dies() {
    // `sh` starts the simulator in the background, prints its pid, waits (bounded) until the
    // simulator is up (its `pty` line: it noted its parent before printing it) and exits. A
    // simulator that started only after its parent was gone would have nothing to notice.
    let out_file =
        std::env::temp_dir().join(format!("gonio-sim-parent-{}.out", std::process::id()));
    let out = Command::new("sh")
        .arg("-c")
        .arg(format!(
            "{} --material mirror >{f} 2>/dev/null & echo $!; \
             n=0; while [ ! -s {f} ] && [ $n -lt 1200 ]; do sleep 0.05; n=$((n+1)); done",
            env!("CARGO_BIN_EXE_gonio-sim"),
            f = out_file.display()
        ))
        .output()
        .expect("run sh");
    assert!(
        std::fs::metadata(&out_file).is_ok_and(|m| m.len() > 0),
        "gonio-sim did not start within 60 s"
    );
    let pid: u32 = String::from_utf8_lossy(&out.stdout)
        .trim()
        .parse()
        .expect("pid");
    let alive = |pid: u32| {
        std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .map(|s| !s.contains(") Z "))
            .unwrap_or(false)
    };
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while alive(pid) && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    let still = alive(pid);
    if still {
        let _ = Command::new("kill").arg(pid.to_string()).status();
    }
    let _ = std::fs::remove_file(&out_file);
    assert!(!still, "gonio-sim {pid} outlived its parent by 10 s");
}
