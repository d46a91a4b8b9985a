//! `goniod fit walter`: fit pab-opto files to the Walter model.
//!
//! Owned by the Walter fit (issue 6) work; replace this placeholder with the real command.

use anyhow::Result;

/// Arguments of `goniod fit walter`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    anyhow::bail!("`goniod fit walter` is not available in this build yet")
}
