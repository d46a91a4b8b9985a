//! Reading pab-opto files for the commands that start from them (`fit walter`, `fit ward`,
//! `compare`, `stability`): one path, [`goniod::store::pabopto_io::read_files`], which reads
//! the files in parallel through the core reader; the reader's warnings go to stderr here.

use anyhow::Result;
use goniod::bsdf::measured::IncidentSet;
use goniod::formats::pabopto::ReadOptions;
use goniod::store::pabopto_io::read_files;
use std::path::PathBuf;

/// Reads every file (in parallel; each is streamed) into incident sets, in the order given.
pub fn read_sets(files: &[PathBuf], opts: &ReadOptions) -> Result<Vec<IncidentSet>> {
    let read = read_files(files, opts)?;
    Ok(read
        .into_iter()
        .map(|r| {
            for w in &r.data.warnings {
                eprintln!("warning: {}: {w}", r.name);
            }
            r.data.set
        })
        .collect())
}

/// [`ReadOptions`] with only the flip set (calibrated DSF/BSDF files).
pub fn flip_only(flip: bool) -> ReadOptions {
    ReadOptions {
        flip,
        ..ReadOptions::default()
    }
}
