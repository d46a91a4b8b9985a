//! `goniod export SCAN --dir DIR`: write a stored scan as pab-opto files, one per incident
//! direction and hemisphere, that RADIANCE's `pabopto2bsdf` accepts.

use anyhow::{Context, Result};
use goniod::store::pabopto_io::export;
use goniod::store::{Store, DEFAULT_DB};
use std::path::PathBuf;

/// Arguments of `goniod export`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scan id.
    pub scan: i64,
    /// Output directory (created if missing).
    #[arg(long)]
    pub dir: PathBuf,
    /// SQLite database.
    #[arg(long, default_value = DEFAULT_DB)]
    pub database: PathBuf,
    /// Write into a folder that already holds files (refused otherwise).
    #[arg(long)]
    pub force: bool,
}

pub fn run(a: Args) -> Result<()> {
    let rt = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    rt.block_on(async {
        let store = Store::open(&a.database).await?;
        let r = export(&store, a.scan, &a.dir, a.force).await?;
        for (p, n) in &r.files {
            println!("{} {n}", p.display());
        }
        if r.skipped > 0 {
            eprintln!(
                "{} samples left out (blind, saturated or beyond the hemisphere)",
                r.skipped
            );
        }
        Ok(())
    })
}
