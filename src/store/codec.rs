//! The packed sample format of a segment BLOB.
//!
//! One BLOB per sweep segment instead of one row per sample: `goniod bench store` measured the
//! two and the BLOB is both faster to ingest and smaller on disk (docs/benchmarks.md, "Store").
//!
//! Version 2 (written): a version byte, the sample count (u32 LE), then the 46-byte records
//! *byte-transposed* (all samples' byte 0 of `seq`, then byte 1, ..., field by field) and
//! deflated at the fastest level. Along a sweep theta is constant, phi and time change by a
//! fixed step and values vary smoothly, so the high bytes repeat and deflate removes them.
//! Version 1 (read only): the version byte followed by the plain records. All values keep
//! their exact f64 bit patterns: export and re-import must give back the same numbers, and a
//! corrupt BLOB is detected by its length or by deflate.

use crate::bsdf::Angles;
use thiserror::Error;

/// Version byte of the BLOBs this goniod writes.
pub const CODEC_VERSION: u8 = 2;
/// The uncompressed record layout, still readable.
const PLAIN_VERSION: u8 = 1;
/// Bytes per encoded sample.
pub const RECORD_BYTES: usize = 46;

/// `flags` bit: the detector was saturated (out of range) for this sample.
pub const FLAG_SATURATED: u8 = 1;
/// `flags` bit: the head shadowed the beam; the value is not a measurement of the sample.
pub const FLAG_BLIND: u8 = 2;
/// `flags` bit: imported from a file; `seq`, `time_s`, `raw` and `range` carry no information.
pub const FLAG_IMPORTED: u8 = 4;

/// One stored sample: what the device reported and what calibration made of it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StoredSample {
    /// Device sequence number within the sweep.
    pub seq: u32,
    /// Device time stamp, seconds.
    pub time_s: f64,
    /// Outgoing direction in the sample frame, RADIANCE angles.
    pub outgoing: Angles,
    /// Raw detector signal as reported.
    pub raw: f64,
    /// Detector range index the raw signal belongs to.
    pub range: u8,
    /// Calibrated BSDF, 1/sr.
    pub bsdf: f64,
    /// `FLAG_*` bits.
    pub flags: u8,
}

/// A BLOB that is not a valid sample array.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum CodecError {
    #[error("empty sample blob")]
    Empty,
    #[error("sample blob has codec version {0}, this goniod reads versions 1 and {CODEC_VERSION}")]
    Version(u8),
    #[error("sample blob holds {0} bytes after the version byte: too short or not whole records")]
    Length(usize),
    #[error("sample blob is not valid deflate data or holds the wrong amount: {0}")]
    Deflate(String),
}

fn record(s: &StoredSample, out: &mut Vec<u8>) {
    out.extend_from_slice(&s.seq.to_le_bytes());
    out.extend_from_slice(&s.time_s.to_le_bytes());
    out.extend_from_slice(&s.outgoing.theta.to_le_bytes());
    out.extend_from_slice(&s.outgoing.phi.to_le_bytes());
    out.extend_from_slice(&s.raw.to_le_bytes());
    out.extend_from_slice(&s.bsdf.to_le_bytes());
    out.push(s.range);
    out.push(s.flags);
}

/// Encodes samples into a (version 2) BLOB.
pub fn encode(samples: &[StoredSample]) -> Vec<u8> {
    use std::io::Write;
    let n = samples.len();
    let mut plain = Vec::with_capacity(n * RECORD_BYTES);
    for s in samples {
        record(s, &mut plain);
    }
    // Transpose: byte j of record i goes to j * n + i.
    let mut shuffled = vec![0u8; plain.len()];
    for (i, r) in plain.chunks_exact(RECORD_BYTES).enumerate() {
        for (j, &b) in r.iter().enumerate() {
            shuffled[j * n + i] = b;
        }
    }
    let mut out = Vec::with_capacity(5 + plain.len() / 2);
    out.push(CODEC_VERSION);
    out.extend_from_slice(&(n as u32).to_le_bytes());
    let mut z = flate2::write::DeflateEncoder::new(out, flate2::Compression::fast());
    // Writing into a Vec cannot fail.
    let _ = z.write_all(&shuffled);
    z.finish().unwrap_or_default()
}

/// Encodes samples as plain (version 1) records, for comparison in benchmarks.
pub fn encode_plain(samples: &[StoredSample]) -> Vec<u8> {
    let mut out = Vec::with_capacity(1 + samples.len() * RECORD_BYTES);
    out.push(PLAIN_VERSION);
    for s in samples {
        record(s, &mut out);
    }
    out
}

fn f64_at(b: &[u8], at: usize) -> f64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    f64::from_le_bytes(a)
}

fn from_record(r: &[u8]) -> StoredSample {
    StoredSample {
        seq: u32::from_le_bytes([r[0], r[1], r[2], r[3]]),
        time_s: f64_at(r, 4),
        outgoing: Angles::new(f64_at(r, 12), f64_at(r, 20)),
        raw: f64_at(r, 28),
        bsdf: f64_at(r, 36),
        range: r[44],
        flags: r[45],
    }
}

/// Decodes a BLOB made by [`encode`] or [`encode_plain`].
pub fn decode(blob: &[u8]) -> Result<Vec<StoredSample>, CodecError> {
    use std::io::Read;
    let (&version, body) = blob.split_first().ok_or(CodecError::Empty)?;
    match version {
        PLAIN_VERSION => {
            if body.len() % RECORD_BYTES != 0 {
                return Err(CodecError::Length(body.len()));
            }
            Ok(body.chunks_exact(RECORD_BYTES).map(from_record).collect())
        }
        CODEC_VERSION => {
            if body.len() < 4 {
                return Err(CodecError::Length(body.len()));
            }
            let n = u32::from_le_bytes([body[0], body[1], body[2], body[3]]) as usize;
            let want = n
                .checked_mul(RECORD_BYTES)
                .ok_or_else(|| CodecError::Deflate(format!("{n} samples is too many")))?;
            let mut shuffled = Vec::with_capacity(want.min(1 << 26));
            flate2::read::DeflateDecoder::new(&body[4..])
                .take(want as u64 + 1)
                .read_to_end(&mut shuffled)
                .map_err(|e| CodecError::Deflate(e.to_string()))?;
            if shuffled.len() != want {
                return Err(CodecError::Deflate(format!(
                    "{} bytes for {n} samples",
                    shuffled.len()
                )));
            }
            let mut r = [0u8; RECORD_BYTES];
            Ok((0..n)
                .map(|i| {
                    for (j, b) in r.iter_mut().enumerate() {
                        *b = shuffled[j * n + i];
                    }
                    from_record(&r)
                })
                .collect())
        }
        v => Err(CodecError::Version(v)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn round_trips_bit_exactly(v in prop::collection::vec(
            (any::<u32>(), any::<f64>(), any::<f64>(), any::<f64>(), any::<f64>(), any::<f64>(), any::<u8>(), any::<u8>()), 0..50)) {
            let s: Vec<StoredSample> = v.iter().map(|&(seq, t, th, ph, raw, b, r, f)| StoredSample {
                seq, time_s: t, outgoing: Angles::new(th, ph), raw, range: r, bsdf: b, flags: f,
            }).collect();
            let plain = encode_plain(&s);
            prop_assert_eq!(plain.len(), 1 + s.len() * RECORD_BYTES);
            prop_assert_eq!(encode_plain(&decode(&encode(&s)).unwrap()), plain.clone());
            prop_assert_eq!(encode_plain(&decode(&plain).unwrap()), plain);
            let back = decode(&encode(&s)).unwrap();
            prop_assert_eq!(back.len(), s.len());
            for (a, b) in s.iter().zip(&back) {
                prop_assert_eq!(a.time_s.to_bits(), b.time_s.to_bits());
                prop_assert_eq!(a.outgoing.theta.to_bits(), b.outgoing.theta.to_bits());
                prop_assert_eq!(a.outgoing.phi.to_bits(), b.outgoing.phi.to_bits());
                prop_assert_eq!(a.raw.to_bits(), b.raw.to_bits());
                prop_assert_eq!(a.bsdf.to_bits(), b.bsdf.to_bits());
                prop_assert_eq!((a.seq, a.range, a.flags), (b.seq, b.range, b.flags));
            }
        }

        #[test]
        fn random_bytes_never_panic(b in prop::collection::vec(any::<u8>(), 0..200)) {
            let _ = decode(&b);
        }
    }

    #[test]
    fn bad_blobs_are_named() {
        assert_eq!(decode(&[]), Err(CodecError::Empty));
        assert_eq!(decode(&[9]), Err(CodecError::Version(9)));
        assert_eq!(decode(&[1, 0, 0]), Err(CodecError::Length(2)));
        assert!(matches!(
            decode(&[2, 5, 0, 0, 0, 1, 2]),
            Err(CodecError::Deflate(_))
        ));
        let mut blob = encode(&[]);
        blob[1] = 3; // claims three samples, holds none
        assert!(matches!(decode(&blob), Err(CodecError::Deflate(_))));
    }
}
