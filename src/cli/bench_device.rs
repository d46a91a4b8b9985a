//! `goniod bench device`: driver throughput through a pty.
//!
//! Owned by the device (issue 3) work; replace this placeholder with the real command.

use anyhow::Result;

/// Arguments of `goniod bench device`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    anyhow::bail!("`goniod bench device` is not available in this build yet")
}
