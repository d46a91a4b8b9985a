//! The packed sample format of a segment BLOB.
//!
//! One BLOB per sweep segment instead of one row per sample: `goniod bench store` measured the
//! two and the BLOB is both faster to ingest and smaller on disk (docs/benchmarks.md, "Store").
//! The layout is a version byte followed by fixed 46-byte little-endian records, so decoding a
//! segment is a single pass with no parsing and a truncated or corrupt BLOB is detected by its
//! length. All angles and values are stored as f64 bit patterns: export and re-import must give
//! back exactly the same numbers.

use crate::bsdf::Angles;
use thiserror::Error;

/// Version byte at the start of every BLOB.
pub const CODEC_VERSION: u8 = 1;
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
    #[error("sample blob has codec version {0}, this goniod reads version {CODEC_VERSION}")]
    Version(u8),
    #[error(
        "sample blob holds {0} bytes after the version byte, not a multiple of {RECORD_BYTES}"
    )]
    Length(usize),
}

/// Encodes samples into a BLOB.
pub fn encode(samples: &[StoredSample]) -> Vec<u8> {
    let mut out = Vec::with_capacity(1 + samples.len() * RECORD_BYTES);
    out.push(CODEC_VERSION);
    for s in samples {
        out.extend_from_slice(&s.seq.to_le_bytes());
        out.extend_from_slice(&s.time_s.to_le_bytes());
        out.extend_from_slice(&s.outgoing.theta.to_le_bytes());
        out.extend_from_slice(&s.outgoing.phi.to_le_bytes());
        out.extend_from_slice(&s.raw.to_le_bytes());
        out.extend_from_slice(&s.bsdf.to_le_bytes());
        out.push(s.range);
        out.push(s.flags);
    }
    out
}

fn f64_at(b: &[u8], at: usize) -> f64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    f64::from_le_bytes(a)
}

/// Decodes a BLOB made by [`encode`].
pub fn decode(blob: &[u8]) -> Result<Vec<StoredSample>, CodecError> {
    let (&version, body) = blob.split_first().ok_or(CodecError::Empty)?;
    if version != CODEC_VERSION {
        return Err(CodecError::Version(version));
    }
    if body.len() % RECORD_BYTES != 0 {
        return Err(CodecError::Length(body.len()));
    }
    Ok(body
        .chunks_exact(RECORD_BYTES)
        .map(|r| StoredSample {
            seq: u32::from_le_bytes([r[0], r[1], r[2], r[3]]),
            time_s: f64_at(r, 4),
            outgoing: Angles::new(f64_at(r, 12), f64_at(r, 20)),
            raw: f64_at(r, 28),
            bsdf: f64_at(r, 36),
            range: r[44],
            flags: r[45],
        })
        .collect())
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
            let blob = encode(&s);
            prop_assert_eq!(blob.len(), 1 + s.len() * RECORD_BYTES);
            let back = decode(&blob).unwrap();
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
    }
}
