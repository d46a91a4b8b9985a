//! `goniod bench store`: SQLite ingest rate.
//!
//! Owned by the acquisition (issue 4) work; replace this placeholder with the real command.

use anyhow::Result;

/// Arguments of `goniod bench store`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    anyhow::bail!("`goniod bench store` is not available in this build yet")
}
