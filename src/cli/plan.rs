//! `goniod plan`: scan plan validation (plan check).
//!
//! Owned by the acquisition (issue 4) work; replace this placeholder with the real command.

use anyhow::Result;

/// Arguments of `goniod plan`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    anyhow::bail!("`goniod plan` is not available in this build yet")
}
