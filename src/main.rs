//! goniod command line: the binary edge, where library errors become `anyhow` reports.

use anyhow::Result;
use clap::Parser;

mod cli;

/// Counts heap bytes so `goniod compare` can report each candidate's peak memory
/// (`goniod::memory`).
#[global_allocator]
static ALLOC: goniod::memory::Counting = goniod::memory::Counting;

fn main() -> Result<()> {
    let args = cli::Cli::parse();
    cli::run(args)
}
