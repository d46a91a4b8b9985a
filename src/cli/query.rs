//! `goniod query`: evaluate a model at direction pairs read from stdin.
//!
//! Owned by the foundation work; replace this placeholder with the real command.

use anyhow::Result;

/// Arguments of `goniod query`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    anyhow::bail!("`goniod query` is not available in this build yet")
}
