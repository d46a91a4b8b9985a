//! `goniod info`: components, basis, hemispherical values and health of a model.
//!
//! Owned by the foundation work; replace this placeholder with the real command.

use anyhow::Result;

/// Arguments of `goniod info`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    anyhow::bail!("`goniod info` is not available in this build yet")
}
