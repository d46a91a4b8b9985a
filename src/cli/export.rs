//! `goniod export`: write a scan as pab-opto files.
//!
//! Owned by the acquisition (issue 4) work; replace this placeholder with the real command.

use anyhow::Result;

/// Arguments of `goniod export`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    anyhow::bail!("`goniod export` is not available in this build yet")
}
