//! Moving scans between the store and pab-opto files (REFERENCE §3).
//!
//! * Import: each file goes through the core reader ([`crate::formats::pabopto::read`]), which
//!   validates it and decides its component, and then through the core calibration
//!   ([`crate::formats::pabopto::calibration`]), which turns raw Mountain exports into DSF (or
//!   keeps them in relative units on purpose) and refuses truncated copies. The file becomes
//!   one block (and one segment) of a new scan; the scan records the calibration, the units
//!   and a content hash of the samples as read, and content already stored is refused unless
//!   asked for again. Angles are kept exactly as written whenever the file is in plain
//!   RADIANCE coordinates (`#upphi 90`, no flip), so export → import is exact.
//! * Export: one file per (incident direction, hemisphere) block, named only from the block
//!   (`front-reflection-theta30-phi0.txt`; incident angles rounded to the instrument's 0.001°
//!   in the name and the header), never from ids or times, with exactly three numbers per
//!   record, each the shortest text that reads back as the stored value. An export never
//!   writes into a folder that holds anything unless forced. Range, time and sequence stay in the database: `pabopto2bsdf` misreads extra
//!   columns. Blind and saturated samples are left out (they are not measurements of the
//!   sample's BSDF), as is anything on the other side of the surface.

use super::codec::{StoredSample, FLAG_BLIND, FLAG_IMPORTED, FLAG_SATURATED};
use super::{NewScan, ScanSource, SegmentRow, Store, StoreError};
use crate::bsdf::{Angles, Hemisphere, Side};
use crate::formats::pabopto::calibration::{self, Calibration, CalibrationError, InputPolicy};
use crate::formats::pabopto::{self, PabOpto, PabOptoError, RawHandling, ReadOptions};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::fs::File;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors of import and export.
#[derive(Debug, Error)]
pub enum ExchangeError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Format(#[from] PabOptoError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("no files to import")]
    NoFiles,
    #[error("scan {scan}: {message}")]
    Plan { scan: i64, message: String },
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
    #[error(
        "these samples are already stored as scan {scan} (material {material}, imported \
         {created_at}); pass --again to import them once more"
    )]
    AlreadyImported {
        scan: i64,
        material: String,
        created_at: String,
    },
    #[error("{}: the folder is not empty; pass --force to write into it", .0.display())]
    NotEmpty(PathBuf),
}

/// How to import.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImportOptions {
    /// RADIANCE's `pabopto2bsdf -t`.
    pub flip: bool,
    /// How raw exports become DSF; `None` refuses raw files with the list of choices.
    pub calibration: Option<Calibration>,
    pub policy: InputPolicy,
    /// Import even if the same samples are already stored.
    pub again: bool,
}

/// One (incident direction, hemisphere) block of a scan.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Block {
    pub incident: Angles,
    pub hemisphere: Hemisphere,
}

impl Block {
    /// The side the source is on.
    pub fn source(&self) -> Side {
        if self.incident.theta > 90.0 {
            Side::Back
        } else {
            Side::Front
        }
    }
    /// The side the detector is on.
    pub fn detector(&self) -> Side {
        match self.hemisphere {
            Hemisphere::Reflection => self.source(),
            Hemisphere::Transmission => self.source().other(),
        }
    }
    /// The export file name: only side, hemisphere, theta and phi (to 0.001°).
    pub fn file_name(&self) -> String {
        format!(
            "{}-{}-theta{}-phi{}.txt",
            self.source().as_str(),
            self.hemisphere.as_str(),
            instrument_angle(self.incident.theta),
            instrument_angle(self.incident.phi)
        )
    }
}

/// What an imported scan stores as its plan: where it came from and its blocks.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImportPlan {
    pub imported_from: Vec<String>,
    pub blocks: Vec<Block>,
    /// The calibration note per file.
    pub calibration: Vec<String>,
    /// What the values are in (`1/sr` or `relative units`).
    #[serde(default)]
    pub units: Option<String>,
}

/// Result of an import.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportReport {
    pub scan: i64,
    pub samples: u64,
    pub warnings: Vec<String>,
    /// `1/sr` or `relative units`.
    pub units: String,
    /// The calibration applied to the raw files (`AsMeasured` when none was raw).
    pub calibration: Calibration,
    pub content_hash: String,
}

/// SHA-256 of one file's samples as read (before calibration): incident direction,
/// component, then every outgoing direction and value, bit for bit.
fn file_digest(p: &PabOpto) -> [u8; 32] {
    let mut h = Sha256::new();
    let i = p.set.incident.vec();
    for x in [i.x, i.y, i.z] {
        h.update(x.to_bits().to_le_bytes());
    }
    h.update(p.set.component.name().as_bytes());
    for s in &p.set.samples {
        let o = s.outgoing.vec();
        for x in [o.x, o.y, o.z, s.value] {
            h.update(x.to_bits().to_le_bytes());
        }
    }
    h.finalize().into()
}

/// The content hash of a set of files: SHA-256 of their sorted file digests, so the order in
/// which the files are named does not matter.
fn content_hash(mut digests: Vec<[u8; 32]>) -> String {
    digests.sort();
    let mut h = Sha256::new();
    for d in &digests {
        h.update(d);
    }
    let out: [u8; 32] = h.finalize().into();
    out.iter().map(|b| format!("{b:02x}")).collect()
}

/// Exact angles as written in the file's data lines, when the reader applied no transform
/// (`#upphi 90`, no flip); `None` when they cannot be recovered one-to-one. Streams `input`
/// (a second pass over the file) line by line.
fn written_angles(
    input: impl BufRead,
    p: &PabOpto,
    opts: &ReadOptions,
) -> Result<Option<Vec<Angles>>, std::io::Error> {
    if opts.flip || p.header.upphi != 90.0 {
        return Ok(None);
    }
    let mut out = Vec::with_capacity(p.set.samples.len());
    let mut in_data = false;
    for line in input.lines() {
        let line = line?;
        if !in_data && line.starts_with('#') {
            continue;
        }
        in_data = true;
        let mut it = line.split_whitespace();
        let (Some(t), Some(ph)) = (it.next(), it.next()) else {
            continue;
        };
        let (Ok(t), Ok(ph)) = (t.parse::<f64>(), ph.parse::<f64>()) else {
            return Ok(None);
        };
        if t == 90.0 {
            continue; // the reader drops the horizon
        }
        out.push(Angles::new(t, ph));
    }
    if out.len() != p.set.samples.len() {
        return Ok(None);
    }
    // Same points in the same order, or give up.
    let same = out
        .iter()
        .zip(&p.set.samples)
        .all(|(a, s)| a.dir().angle_to(s.outgoing) < 1e-9);
    Ok(same.then_some(out))
}

/// Read-buffer size: large enough that a file's lines are parsed from memory in few `read`
/// calls, small enough to stay in the cache of the core doing the parsing.
const READ_BUFFER: usize = 256 * 1024;

/// Opens `path` for streaming.
fn open(path: &Path) -> Result<BufReader<File>, ExchangeError> {
    File::open(path)
        .map(|f| BufReader::with_capacity(READ_BUFFER, f))
        .map_err(|source| ExchangeError::Io {
            path: path.to_path_buf(),
            source,
        })
}

/// One file read by [`read_files`].
#[derive(Clone, Debug, PartialEq)]
pub struct ReadFile {
    /// The path as given, as it appears in messages.
    pub name: String,
    pub data: PabOpto,
}

/// Reads pab-opto files through the core reader, several at once (one rayon task per file,
/// each file streamed). The result is in the order of `files`; on failure, the error of the
/// first failing file in that order, so messages do not depend on thread scheduling. Every
/// route that starts from files (the fits, comparison, stability, import) reads through here.
pub fn read_files(files: &[PathBuf], opts: &ReadOptions) -> Result<Vec<ReadFile>, ExchangeError> {
    let each: Vec<Result<ReadFile, ExchangeError>> = files
        .par_iter()
        .map(|f| {
            let name = f.display().to_string();
            let data = pabopto::read(open(f)?, &name, opts)?;
            Ok(ReadFile { name, data })
        })
        .collect();
    each.into_iter().collect()
}

/// One file of an import, read, hashed and calibrated.
struct Prepared {
    name: String,
    data: PabOpto,
    angles: Option<Vec<Angles>>,
    digest: [u8; 32],
    applied: Calibration,
    warnings: Vec<String>,
}

/// Imports pab-opto files as one new scan of `material`.
pub async fn import(
    store: &Store,
    files: &[PathBuf],
    material: &str,
    iopts: &ImportOptions,
) -> Result<ImportReport, ExchangeError> {
    if files.is_empty() {
        return Err(ExchangeError::NoFiles);
    }
    let opts = &ReadOptions {
        flip: iopts.flip,
        raw: RawHandling::Uncalibrated,
    };
    let mut read = Vec::with_capacity(files.len());
    let mut digests = Vec::with_capacity(files.len());
    let mut applied = Vec::with_capacity(files.len());
    let mut warnings = Vec::new();
    for r in prepare(files, opts, iopts)? {
        let r = r?;
        digests.push(r.digest);
        warnings.extend(r.warnings.iter().map(|w| format!("{}: {w}", r.name)));
        applied.push(r.applied);
        read.push((r.name, r.data, r.angles));
    }
    let hash = content_hash(digests);
    if !iopts.again {
        if let Some(rec) = store.scans_with_content(&hash).await?.into_iter().next() {
            return Err(ExchangeError::AlreadyImported {
                scan: rec.id,
                material: rec.material,
                created_at: rec.created_at,
            });
        }
    }
    let relative = applied.iter().any(Calibration::is_relative);
    let units = if relative {
        calibration::RELATIVE_UNITS
    } else {
        calibration::ABSOLUTE_UNITS
    };
    let scan_calibration = applied
        .iter()
        .find(|c| **c != Calibration::AsMeasured)
        .cloned()
        .unwrap_or(Calibration::AsMeasured);
    let plan = import_plan(&read, opts.flip, &applied, units, &mut warnings);
    let total: u64 = read
        .iter()
        .map(|(_, p, _)| p.set.samples.len() as u64)
        .sum();
    let scan = store
        .create_scan(&NewScan::plain(
            material,
            ScanSource::Import,
            serde_json::to_string(&plan).unwrap_or_default(),
            "running",
            total,
        ))
        .await?;
    commit_files(store, scan, &read, &plan).await?;
    store
        .set_scan_import(
            scan,
            units,
            &serde_json::to_string(&scan_calibration).unwrap_or_default(),
            &hash,
        )
        .await?;
    store.set_scan_state(scan, "done", Some("imported")).await?;
    Ok(ImportReport {
        scan,
        samples: total,
        warnings,
        units: units.to_string(),
        calibration: scan_calibration,
        content_hash: hash,
    })
}

/// A file as read for import: its name, data and the outgoing angles as written.
type ReadBack = (String, PabOpto, Option<Vec<Angles>>);

/// The stored plan of an import: where each block came from, its incident direction (as
/// written in the file where that is exact) and hemisphere, and the calibration applied.
fn import_plan(
    read: &[ReadBack],
    flip: bool,
    applied: &[Calibration],
    units: &str,
    warnings: &mut Vec<String>,
) -> ImportPlan {
    let mut plan = ImportPlan {
        imported_from: Vec::new(),
        blocks: Vec::new(),
        calibration: applied.iter().map(Calibration::note).collect(),
        units: Some(units.to_string()),
    };
    for (name, p, _) in read {
        let incident = match (flip, p.header.upphi == 90.0, p.header.incident_as_written()) {
            (false, true, Some(a)) => a,
            _ => p.set.incident.angles(),
        };
        plan.imported_from.push(name.clone());
        plan.blocks.push(Block {
            incident,
            hemisphere: p.set.component.kind,
        });
        warnings.extend(p.warnings.iter().map(|w| format!("{name}: {w}")));
    }
    plan
}

/// Each file as one committed segment of `scan`, block by block.
async fn commit_files(
    store: &Store,
    scan: i64,
    read: &[ReadBack],
    plan: &ImportPlan,
) -> Result<(), ExchangeError> {
    for (i, ((_, p, angles), b)) in read.iter().zip(&plan.blocks).enumerate() {
        let samples = stored_samples(p, angles.as_deref());
        let row = SegmentRow {
            seg_index: i as u32,
            block: i as u32,
            pass: "import",
            incident: b.incident,
            hemisphere: b.hemisphere,
            det_theta: None,
            det_phi_from: None,
            det_phi_to: None,
            points: samples.len() as u32,
            lamp_monitor: None,
        };
        store.commit_segment(scan, None, &row, &samples).await?;
    }
    Ok(())
}

/// Reads, digests and calibrates every file, several at once. Reading is streamed, never whole
/// (real exports run to 100,000+ lines per file); each file's digest (of the samples as read),
/// calibration and written angles (a second streamed pass) follow in parallel as well. The
/// results keep the order given, so the first error is the first failing file's.
fn prepare(
    files: &[PathBuf],
    opts: &ReadOptions,
    iopts: &ImportOptions,
) -> Result<Vec<Result<Prepared, ExchangeError>>, ExchangeError> {
    Ok(read_files(files, opts)?
        .into_par_iter()
        .zip(files.par_iter())
        .map(|(ReadFile { name, data: mut p }, f)| {
            let digest = file_digest(&p);
            let c =
                calibration::calibrate(&mut p, &name, iopts.calibration.as_ref(), &iopts.policy)?;
            let angles =
                written_angles(open(f)?, &p, opts).map_err(|source| ExchangeError::Io {
                    path: f.clone(),
                    source,
                })?;
            Ok(Prepared {
                name,
                data: p,
                angles,
                digest,
                applied: c.applied,
                warnings: c.warnings,
            })
        })
        .collect())
}

/// A file's samples as stored: the angles as written where they were read (`angles`), no
/// detector values or times (an import has none).
fn stored_samples(p: &PabOpto, angles: Option<&[Angles]>) -> Vec<StoredSample> {
    p.set
        .samples
        .iter()
        .enumerate()
        .map(|(k, s)| StoredSample {
            seq: k as u32,
            time_s: f64::NAN,
            outgoing: angles
                .and_then(|a| a.get(k).copied())
                .unwrap_or_else(|| s.outgoing.angles()),
            raw: f64::NAN,
            range: u8::MAX,
            bsdf: s.value,
            flags: FLAG_IMPORTED,
        })
        .collect()
}

/// What an export wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportReport {
    pub files: Vec<(PathBuf, usize)>,
    /// Samples left out: blind, saturated, not finite, or on the other side of the surface.
    pub skipped: usize,
}

/// The blocks of a stored scan. Every scan's plan JSON lists them under `blocks` (imports in
/// [`ImportPlan`], device scans in the engine's stored plan), so the store needs no knowledge
/// of scan plans. A device scan stored before plans carried `blocks` falls back to the blocks
/// of its committed segments.
pub async fn blocks_of(
    store: &Store,
    scan: i64,
    plan_json: &str,
) -> Result<Vec<Block>, ExchangeError> {
    #[derive(Deserialize)]
    struct WithBlocks {
        #[serde(default)]
        blocks: Vec<Block>,
    }
    let listed = serde_json::from_str::<WithBlocks>(plan_json)
        .map_err(|e| ExchangeError::Plan {
            scan,
            message: format!("stored plan is unreadable: {e}"),
        })?
        .blocks;
    if !listed.is_empty() {
        return Ok(listed);
    }
    let mut seen: Vec<(u32, Block)> = Vec::new();
    for (block, incident, hemisphere) in store.segment_blocks(scan).await? {
        if !seen.iter().any(|(b, _)| *b == block) {
            seen.push((
                block,
                Block {
                    incident,
                    hemisphere,
                },
            ));
        }
    }
    if seen.is_empty() {
        return Err(ExchangeError::Plan {
            scan,
            message: "the stored plan lists no blocks and no segment is stored".into(),
        });
    }
    seen.sort_by_key(|(b, _)| *b);
    // Blocks are numbered densely from 0 in the plan; a missing one would shift the files.
    if seen.iter().enumerate().any(|(k, (b, _))| *b != k as u32) {
        return Err(ExchangeError::Plan {
            scan,
            message: "the stored plan lists no blocks and some blocks have no segments".into(),
        });
    }
    Ok(seen.into_iter().map(|(_, b)| b).collect())
}

/// Writes one pab-opto file per block of `scan` into `dir` (created if missing). A folder that
/// holds anything is refused unless `force`: an export never mixes its files with others.
pub async fn export(
    store: &Store,
    scan: i64,
    dir: &Path,
    force: bool,
) -> Result<ExportReport, ExchangeError> {
    let rec = store.scan(scan).await?;
    let blocks = blocks_of(store, scan, &rec.plan_json).await?;
    if !force {
        let occupied = match std::fs::read_dir(dir) {
            Ok(mut entries) => entries.next().is_some(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => false,
            Err(source) => {
                return Err(ExchangeError::Io {
                    path: dir.to_path_buf(),
                    source,
                })
            }
        };
        if occupied {
            return Err(ExchangeError::NotEmpty(dir.to_path_buf()));
        }
    }
    std::fs::create_dir_all(dir).map_err(|source| ExchangeError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut report = ExportReport {
        files: Vec::new(),
        skipped: 0,
    };
    for (b, block) in blocks.iter().enumerate() {
        let segs = store.segments(scan, Some(b as u32)).await?;
        let path = dir.join(block.file_name());
        let io = |source| ExchangeError::Io {
            path: path.clone(),
            source,
        };
        let mut out = std::io::BufWriter::new(std::fs::File::create(&path).map_err(io)?);
        pabopto::write_header(
            &mut out,
            &rec.material,
            pabopto::WriteFormat::Bsdf,
            instrument_angle(block.incident.theta),
            instrument_angle(block.incident.phi),
        )
        .map_err(io)?;
        let mut written = 0usize;
        let want = block.detector();
        for s in segs.iter().flat_map(|s| s.samples.iter()) {
            let side_ok = match want {
                Side::Front => s.outgoing.theta < 90.0,
                Side::Back => s.outgoing.theta > 90.0,
            };
            let usable = s.flags & (FLAG_BLIND | FLAG_SATURATED) == 0
                && s.bsdf.is_finite()
                && s.outgoing.is_finite()
                && (0.0..=180.0).contains(&s.outgoing.theta);
            if !(side_ok && usable) {
                report.skipped += 1;
                continue;
            }
            pabopto::write_record(&mut out, s.outgoing.theta, s.outgoing.phi, s.bsdf)
                .map_err(io)?;
            written += 1;
        }
        out.flush().map_err(io)?;
        report.files.push((path, written));
    }
    Ok(report)
}

/// An incident angle at the instrument's resolution (0.001°), so the header reads `26.842`, not
/// `26.842099999999995`.
fn instrument_angle(deg: f64) -> f64 {
    let r = (deg * 1000.0).round() / 1000.0;
    // -0.0 would print as "-0".
    if r == 0.0 {
        0.0
    } else {
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Blocks come from the plan's `blocks` list whatever else the plan holds; a scan whose
    /// plan has none falls back to its committed segments.
    #[tokio::test]
    async fn blocks_from_the_plan_list_or_the_segments() {
        for t in
            crate::store::testing::test_stores("blocks_from_the_plan_list_or_the_segment").await
        {
            let store = t.store.clone();
            let blocks = vec![
                Block {
                    incident: Angles::new(30.0, 0.0),
                    hemisphere: Hemisphere::Reflection,
                },
                Block {
                    incident: Angles::new(30.0, 0.0),
                    hemisphere: Hemisphere::Transmission,
                },
            ];
            let new =
                |plan_json: String| NewScan::plain("m", ScanSource::Device, plan_json, "done", 0);
            let listed = serde_json::json!({"plan": {"anything": 1}, "blocks": blocks});
            let a = store.create_scan(&new(listed.to_string())).await.unwrap();
            assert_eq!(
                blocks_of(&store, a, &listed.to_string()).await.unwrap(),
                blocks
            );
            // An older device scan: no list, so the segments tell.
            let old = r#"{"plan": {"incident": []}, "instrument": {}}"#.to_string();
            let b = store.create_scan(&new(old.clone())).await.unwrap();
            assert!(blocks_of(&store, b, &old).await.is_err());
            for (k, blk) in blocks.iter().enumerate() {
                let row = SegmentRow {
                    seg_index: k as u32,
                    block: k as u32,
                    pass: "coarse",
                    incident: blk.incident,
                    hemisphere: blk.hemisphere,
                    det_theta: None,
                    det_phi_from: None,
                    det_phi_to: None,
                    points: 0,
                    lamp_monitor: None,
                };
                store.commit_segment(b, None, &row, &[]).await.unwrap();
            }
            assert_eq!(blocks_of(&store, b, &old).await.unwrap(), blocks);
            assert!(blocks_of(&store, b, "not json").await.is_err());
        }
    }

    #[test]
    fn names_come_from_the_block_only() {
        let b = Block {
            incident: Angles::new(150.0, 22.5),
            hemisphere: Hemisphere::Transmission,
        };
        assert_eq!(b.file_name(), "back-transmission-theta150-phi22.5.txt");
        assert_eq!(b.detector(), Side::Front);
    }
}
