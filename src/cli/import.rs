//! `goniod import FILES... --material NAME`: make a scan from pab-opto files, including raw
//! Mountain exports (given `--scale` or `--normalise`).

use anyhow::{Context, Result};
use goniod::formats::pabopto::{RawHandling, ReadOptions};
use goniod::store::pabopto_io::import;
use goniod::store::{Store, DEFAULT_DB};
use std::path::PathBuf;

/// Arguments of `goniod import`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// pab-opto files, one per incident direction and hemisphere.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Material the new scan belongs to (created if new).
    #[arg(long)]
    pub material: String,
    /// SQLite database (created with its directory if missing).
    #[arg(long, default_value = DEFAULT_DB)]
    pub database: PathBuf,
    /// Raw Mountain exports: multiply the detector values by this to get DSF.
    #[arg(long, conflicts_with = "normalise")]
    pub scale: Option<f64>,
    /// Raw Mountain exports: scale so the DSF integral equals the file's `#front_integral`.
    #[arg(long)]
    pub normalise: bool,
    /// Flip angles (theta, phi) -> (180 - theta, 360 - phi), as `pabopto2bsdf -t`.
    #[arg(long)]
    pub flip: bool,
}

pub fn run(a: Args) -> Result<()> {
    goniod::text::check_name("--material", &a.material)?;
    let raw = match (a.scale, a.normalise) {
        (Some(s), _) => RawHandling::Scale(s),
        (None, true) => RawHandling::NormaliseToFrontIntegral,
        (None, false) => RawHandling::Reject,
    };
    let opts = ReadOptions { flip: a.flip, raw };
    let rt = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    rt.block_on(async {
        let store = Store::open(&a.database).await?;
        let r = import(&store, &a.files, &a.material, &opts).await?;
        for w in &r.warnings {
            eprintln!("warning: {w}");
        }
        println!(
            "scan {} imported: {} files, {} samples",
            r.scan,
            a.files.len(),
            r.samples
        );
        Ok(())
    })
}
