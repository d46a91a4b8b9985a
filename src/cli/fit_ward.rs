//! `goniod fit ward`: the data-driven route to tensor trees and Klems.
//!
//! Owned by the Ward route (issue 7) work; replace this placeholder with the real command.

use anyhow::Result;

/// Arguments of `goniod fit ward`.
#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    anyhow::bail!("`goniod fit ward` is not available in this build yet")
}
