//! `goniod scan`: run scans from the command line against a device.
//!
//! Owned by the acquisition (issue 4) work; replace this placeholder with the real command.

use anyhow::Result;

/// Arguments of `goniod scan`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    anyhow::bail!("`goniod scan` is not available in this build yet")
}
