//! `goniod bench ward`: Ward route speed and accuracy.
//!
//! Owned by the Ward route (issue 7) work; replace this placeholder with the real command.

use anyhow::Result;

/// Arguments of `goniod bench ward`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    anyhow::bail!("`goniod bench ward` is not available in this build yet")
}
