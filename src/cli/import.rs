//! `goniod import`: make a scan from pab-opto files.
//!
//! Owned by the acquisition (issue 4) work; replace this placeholder with the real command.

use anyhow::Result;

/// Arguments of `goniod import`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    anyhow::bail!("`goniod import` is not available in this build yet")
}
