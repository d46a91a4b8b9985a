//! `goniod score`: truth metrics of a model against a reference.
//!
//! Owned by the Walter fit (issue 6) work; replace this placeholder with the real command.

use anyhow::Result;

/// Arguments of `goniod score`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    anyhow::bail!("`goniod score` is not available in this build yet")
}
