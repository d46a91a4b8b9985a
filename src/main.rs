//! goniod command line: the binary edge, where library errors become `anyhow` reports.

use anyhow::Result;
use clap::Parser;

mod cli;

fn main() -> Result<()> {
    let args = cli::Cli::parse();
    cli::run(args)
}
