//! `goniod bench walter`: Walter fit speed and accuracy.
//!
//! Owned by the Walter fit (issue 6) work; replace this placeholder with the real command.

use anyhow::Result;

/// Arguments of `goniod bench walter`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    anyhow::bail!("`goniod bench walter` is not available in this build yet")
}
