//! goniod command line: the binary edge, where library errors become `anyhow` reports.
//!
//! A failed command prints its error once, as one readable message (`error: ...` with the
//! chain of causes joined by `: `), and exits with status 1. It never returns the error from
//! `main`, so `RUST_BACKTRACE` does not turn a user's typo into a backtrace.

use clap::Parser;

mod cli;

/// Counts heap bytes so `goniod compare` can report each candidate's peak memory
/// (`goniod::memory`).
#[global_allocator]
static ALLOC: goniod::memory::Counting = goniod::memory::Counting;

fn main() {
    let args = cli::Cli::parse();
    if let Err(e) = cli::run(args) {
        eprintln!("error: {}", message(&e));
        std::process::exit(1);
    }
}

/// The error and its causes on one line, `: `-joined, each text once: many library errors
/// already include their source's text in their own message, and printing the chain as is
/// would repeat it.
fn message(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if text.is_empty() || out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}

#[cfg(test)]
mod tests {
    #[derive(Debug, thiserror::Error)]
    #[error("plan.toml: not a valid plan: {0}")]
    struct Outer(#[source] std::io::Error);

    #[test]
    fn each_cause_is_printed_once() {
        let inner = std::io::Error::other("line 3: bad key");
        let e = anyhow::Error::new(Outer(inner)).context("cannot check the plan");
        assert_eq!(
            super::message(&e),
            "cannot check the plan: plan.toml: not a valid plan: line 3: bad key"
        );
        let plain = anyhow::anyhow!("disk full").context("cannot write x");
        assert_eq!(super::message(&plain), "cannot write x: disk full");
    }
}
