//! `goniod import FILES... --material NAME`: make a scan from pab-opto files, including raw
//! Mountain exports (with one of the calibrations of `calibration_args`).

use super::calibration_args::CalibrationArgs;
use anyhow::{Context, Result};
use goniod::formats::pabopto::calibration::RELATIVE_UNITS;
use goniod::store::pabopto_io::{import, ImportOptions};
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
    /// Flip angles (theta, phi) -> (180 - theta, 360 - phi), as `pabopto2bsdf -t`.
    #[arg(long)]
    pub flip: bool,
    /// Import even if the same samples are already stored (refused otherwise, naming the scan).
    #[arg(long)]
    pub again: bool,
    #[command(flatten)]
    pub calibration: CalibrationArgs,
}

pub fn run(a: Args) -> Result<()> {
    goniod::text::check_name("--material", &a.material)?;
    let cal = a.calibration.resolve(a.flip)?;
    let opts = ImportOptions {
        flip: a.flip,
        calibration: cal.calibration.clone(),
        policy: cal.policy,
        again: a.again,
    };
    let rt = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    rt.block_on(async {
        let store = Store::open(&a.database).await?;
        let r = import(&store, &a.files, &a.material, &opts).await?;
        for w in &r.warnings {
            eprintln!("warning: {w}");
        }
        println!(
            "scan {} imported: {} files, {} samples, values in {} ({})",
            r.scan,
            a.files.len(),
            r.samples,
            r.units,
            r.calibration.note()
        );
        if r.units == RELATIVE_UNITS {
            println!(
                "scan {} holds {RELATIVE_UNITS}: its models and reports are labelled so",
                r.scan
            );
        }
        Ok(())
    })
}
