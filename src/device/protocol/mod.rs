//! goniod's line protocol: one codec shared by the driver and the simulator (docs/protocol.md).
//!
//! Pure and synchronous (no tokio, no I/O), so `gonio-sim` uses it from plain threads. Reading is
//! two steps, as in mini-redis: [`LineBuffer`] cuts the byte stream into lines (enforcing the
//! length cap and resynchronising after an over-long line), then [`decode_line`] turns one line
//! into a [`Frame`] or a [`DecodeError`]. Both are total: every byte string gives frames or
//! errors, never a panic.
//!
//! Every frame is one ASCII line ending in `\n`:
//!
//! * request `TAG VERB args...` (TAG a decimal `u32`),
//! * reply `TAG OK key=value...` or `TAG ERR code text...`,
//! * event `! NAME args...` (untagged),
//! * sample `S seq seg idx time_us dt_mdeg dp_mdeg centicounts range status` (untagged, compact).
//!
//! With CRC on, a line ends `*XXXX`: CRC-16/CCITT-FALSE of everything before the `*`, in hex.
//!
//! The types live here; [`encode`] and the text sanitisers in `encoder.rs`, [`decode_line`] and the
//! field accessors in `decoder.rs`, the [`LineBuffer`] framing in `lines.rs`.

mod decoder;
mod encoder;
mod lines;

pub use decoder::{decode_line, field, field_f64, field_u64};
pub use encoder::{encode, sanitize_text, sanitize_value};
pub use lines::LineBuffer;

use crate::device::geometry::{Axis, AxisPositions, DetectorPos};
pub use crate::device::goniometer::ErrorCode;
use crate::device::goniometer::{RangeMode, SampleStatus, SweepSegment};
use serde::{Deserialize, Serialize};

/// Longest line accepted, terminator included. Bounds memory on both sides.
pub const MAX_LINE: usize = 256;

/// Protocol version spoken by this codec (reported by `ID?`).
pub const PROTOCOL_VERSION: u32 = 1;

/// A streaming sweep request for one segment.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepCmd {
    pub plan: u64,
    pub segment: u32,
    pub path: SweepSegment,
    pub rate_hz: f64,
    /// First sample index to produce (0, or where a resumed segment continues).
    pub start: u32,
    /// Sequence number of sample `start`.
    pub seq0: u64,
}

/// A request verb with its arguments.
#[derive(Clone, Debug, PartialEq)]
pub enum Command {
    /// `ID?`
    Identify,
    /// `LIMITS?`
    Limits,
    /// `DET?`
    Detector,
    /// `STATUS?`
    Status,
    /// `HOME`
    Home,
    /// `MOVE st= sp= dt= dp=`
    Move(AxisPositions),
    /// `STOP`
    Stop,
    /// `LAMP?`
    Lamp,
    /// `SHUTTER open|closed`
    Shutter(bool),
    /// `RANGE auto|N`
    Range(RangeMode),
    /// `INT ms`
    Integration(f64),
    /// `READ`
    Read,
    /// `SWEEP ...`
    Sweep(SweepCmd),
    /// `RESEND seq count`: replay samples from the device's replay buffer.
    Resend { seq: u64, count: u32 },
    /// `CRC on|off`
    Crc(bool),
}

impl Command {
    /// The verb as written on the wire.
    pub fn verb(&self) -> &'static str {
        match self {
            Command::Identify => "ID?",
            Command::Limits => "LIMITS?",
            Command::Detector => "DET?",
            Command::Status => "STATUS?",
            Command::Home => "HOME",
            Command::Move(_) => "MOVE",
            Command::Stop => "STOP",
            Command::Lamp => "LAMP?",
            Command::Shutter(_) => "SHUTTER",
            Command::Range(_) => "RANGE",
            Command::Integration(_) => "INT",
            Command::Read => "READ",
            Command::Sweep(_) => "SWEEP",
            Command::Resend { .. } => "RESEND",
            Command::Crc(_) => "CRC",
        }
    }

    /// Whether sending it twice has the same effect as once, so a driver may retry it after a
    /// timeout. `SWEEP` and `RESEND` start output streams; `HOME` and `MOVE` are absolute.
    pub fn idempotent(&self) -> bool {
        !matches!(self, Command::Sweep(_) | Command::Resend { .. })
    }
}

/// A key=value field of an `OK` reply or an event.
pub type Field = (String, String);

/// Outcome of a request.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    Ok(Vec<Field>),
    Err { code: ErrorCode, text: String },
}

/// Untagged device events.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// `! RESET`: the device has (re)booted; it is un-homed and CRC is off.
    Reset,
    /// `! MOVED st= sp= dt= dp=`
    MoveDone(AxisPositions),
    /// `! LIMIT axis`: a hardware limit switch tripped; the axis needs homing.
    Limit(Axis),
    /// `! FAULT code text`
    Fault { code: ErrorCode, text: String },
    /// `! END plan seg count`: a sweep segment finished after `count` samples.
    SweepEnd { plan: u64, segment: u32, count: u32 },
    /// `! THROTTLE seg`: the sweep buffer filled and the device slowed the head.
    Throttle { segment: u32 },
}

/// One sweep sample on the wire: integers only, so it round-trips exactly and stays short.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SampleFrame {
    pub seq: u64,
    pub segment: u32,
    pub index: u32,
    /// Device clock, microseconds.
    pub time_us: u64,
    /// Detector axes, millidegrees.
    pub det_theta_mdeg: i32,
    pub det_phi_mdeg: i32,
    /// Raw counts ×100.
    pub centicounts: u32,
    pub range: u8,
    pub status: SampleStatus,
}

impl SampleFrame {
    pub fn detector(&self) -> DetectorPos {
        DetectorPos {
            theta: self.det_theta_mdeg as f64 / 1000.0,
            phi: self.det_phi_mdeg as f64 / 1000.0,
        }
    }
    pub fn counts(&self) -> f64 {
        self.centicounts as f64 / 100.0
    }
}

/// Everything that travels on the line.
#[derive(Clone, Debug, PartialEq)]
pub enum Frame {
    Request { tag: u32, cmd: Command },
    Reply { tag: u32, outcome: Outcome },
    Event(Event),
    Sample(SampleFrame),
}

/// Why a line did not decode.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("line longer than {MAX_LINE} bytes")]
    TooLong,
    #[error("not ASCII text")]
    NotAscii,
    #[error("empty line")]
    Empty,
    #[error("checksum mismatch (line says {stated:04X}, computed {computed:04X})")]
    Checksum { stated: u16, computed: u16 },
    #[error("malformed checksum suffix")]
    BadChecksumSuffix,
    #[error("unknown verb {0:?}")]
    UnknownVerb(String),
    #[error("bad field {field:?}: {detail}")]
    BadField { field: String, detail: String },
    #[error("missing field {0:?}")]
    Missing(String),
    #[error("unrecognised line")]
    Unrecognised,
}

impl DecodeError {
    /// The device's error code for replying to an undecodable request.
    pub fn code(&self) -> ErrorCode {
        match self {
            DecodeError::TooLong => ErrorCode::LineTooLong,
            DecodeError::Checksum { .. } | DecodeError::BadChecksumSuffix => ErrorCode::Checksum,
            DecodeError::UnknownVerb(_) => ErrorCode::UnknownVerb,
            _ => ErrorCode::BadArgument,
        }
    }
}

/// CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF): small, and enough to catch the dropped and
/// flipped bytes a serial line produces.
pub fn crc16(data: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &b in data {
        crc ^= (b as u16) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x1021
            } else {
                crc << 1
            };
        }
    }
    crc
}

// ---------------------------------------------------------------------------------------------
// Encoding

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_matches_the_standard_check_value() {
        assert_eq!(crc16(b"123456789"), 0x29B1);
    }

    #[test]
    fn request_and_reply_round_trip_with_crc() {
        let f = Frame::Request {
            tag: 7,
            cmd: Command::Move(AxisPositions::from_array([30.0, 0.0, 60.5, 180.0])),
        };
        let line = encode(&f, true);
        assert!(line.ends_with('\n') && line.contains('*'));
        assert_eq!(decode_line(line.as_bytes()), Ok((f, true)));
        let r = Frame::Reply {
            tag: 7,
            outcome: Outcome::Err {
                code: ErrorCode::SoftLimit,
                text: "dt 200 outside [0, 180]".into(),
            },
        };
        assert_eq!(decode_line(encode(&r, false).as_bytes()), Ok((r, false)));
    }

    #[test]
    fn flipped_byte_fails_the_checksum() {
        let f = Frame::Event(Event::SweepEnd {
            plan: 1,
            segment: 2,
            count: 300,
        });
        let mut line = encode(&f, true).into_bytes();
        line[6] = b'9';
        assert!(matches!(
            decode_line(&line),
            Err(DecodeError::Checksum { .. })
        ));
    }

    #[test]
    fn long_lines_are_cut_and_the_stream_resyncs() {
        let mut lb = LineBuffer::new();
        let mut got = Vec::new();
        let mut bytes = vec![b'x'; 500];
        bytes.extend_from_slice(b"\n1 HOME\n");
        lb.push(&bytes, |r| got.push(r.map(|l| l.to_vec())));
        assert_eq!(got, vec![Err(DecodeError::TooLong), Ok(b"1 HOME".to_vec())]);
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        for s in [
            "",
            "*",
            "1",
            "1 MOVE st=1",
            "! END 1",
            "S 1 2",
            "1 ERR nope",
            "\u{1}",
        ] {
            assert!(decode_line(s.as_bytes()).is_err(), "{s:?}");
        }
    }
}
