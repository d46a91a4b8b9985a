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

use crate::device::geometry::{Axis, AxisPositions, DetectorPos};
use crate::device::goniometer::{RangeMode, SampleStatus, SweepSegment};
use serde::{Deserialize, Serialize};
use std::fmt::{self, Write as _};

/// Longest line accepted, terminator included. Bounds memory on both sides.
pub const MAX_LINE: usize = 256;

/// Protocol version spoken by this codec (reported by `ID?`).
pub const PROTOCOL_VERSION: u32 = 1;

/// Error codes of `ERR` replies and `FAULT` events.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ErrorCode {
    UnknownVerb,
    BadArgument,
    SoftLimit,
    NotHomed,
    Busy,
    LimitSwitch,
    Stall,
    OverRange,
    Checksum,
    LineTooLong,
    /// `RESEND` asked for samples no longer in the device's replay buffer.
    Gone,
}

impl ErrorCode {
    pub const ALL: [ErrorCode; 11] = [
        ErrorCode::UnknownVerb,
        ErrorCode::BadArgument,
        ErrorCode::SoftLimit,
        ErrorCode::NotHomed,
        ErrorCode::Busy,
        ErrorCode::LimitSwitch,
        ErrorCode::Stall,
        ErrorCode::OverRange,
        ErrorCode::Checksum,
        ErrorCode::LineTooLong,
        ErrorCode::Gone,
    ];

    /// Wire spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            ErrorCode::UnknownVerb => "unknown-verb",
            ErrorCode::BadArgument => "bad-argument",
            ErrorCode::SoftLimit => "soft-limit",
            ErrorCode::NotHomed => "not-homed",
            ErrorCode::Busy => "busy",
            ErrorCode::LimitSwitch => "limit-switch",
            ErrorCode::Stall => "stall",
            ErrorCode::OverRange => "over-range",
            ErrorCode::Checksum => "checksum",
            ErrorCode::LineTooLong => "line-too-long",
            ErrorCode::Gone => "gone",
        }
    }

    pub fn parse(s: &str) -> Option<ErrorCode> {
        ErrorCode::ALL.into_iter().find(|c| c.as_str() == s)
    }
}

impl fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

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

/// Encodes a frame as one line, `\n` included, with a CRC suffix when `crc` is set.
pub fn encode(frame: &Frame, crc: bool) -> String {
    let mut s = String::with_capacity(64);
    write_body(frame, &mut s);
    if crc {
        let c = crc16(s.as_bytes());
        let _ = write!(s, "*{c:04X}");
    }
    s.push('\n');
    s
}

fn fmt_f(v: f64) -> String {
    // `{}` prints the shortest text that parses back to the same f64.
    format!("{v}")
}

fn write_axes(p: &AxisPositions, s: &mut String) {
    for (ax, v) in Axis::ALL.iter().zip(p.to_array()) {
        let _ = write!(s, " {}={}", ax.code(), fmt_f(v));
    }
}

fn write_fields(fields: &[Field], s: &mut String) {
    for (k, v) in fields {
        let _ = write!(s, " {k}={v}");
    }
}

fn status_char(st: SampleStatus) -> char {
    match st {
        SampleStatus::Ok => 'o',
        SampleStatus::Saturated => 's',
        SampleStatus::Blind => 'b',
    }
}

fn write_body(frame: &Frame, s: &mut String) {
    match frame {
        Frame::Request { tag, cmd } => {
            let _ = write!(s, "{tag} {}", cmd.verb());
            match cmd {
                Command::Move(p) => write_axes(p, s),
                Command::Shutter(open) => s.push_str(if *open { " open" } else { " closed" }),
                Command::Range(RangeMode::Auto) => s.push_str(" auto"),
                Command::Range(RangeMode::Fixed(r)) => {
                    let _ = write!(s, " {r}");
                }
                Command::Integration(ms) => {
                    let _ = write!(s, " {}", fmt_f(*ms));
                }
                Command::Sweep(c) => {
                    let _ = write!(
                        s,
                        " plan={} seg={} t0={} p0={} t1={} p1={} v={} rate={} start={} seq={}",
                        c.plan,
                        c.segment,
                        fmt_f(c.path.from.theta),
                        fmt_f(c.path.from.phi),
                        fmt_f(c.path.to.theta),
                        fmt_f(c.path.to.phi),
                        fmt_f(c.path.speed_deg_s),
                        fmt_f(c.rate_hz),
                        c.start,
                        c.seq0
                    );
                }
                Command::Resend { seq, count } => {
                    let _ = write!(s, " {seq} {count}");
                }
                Command::Crc(on) => s.push_str(if *on { " on" } else { " off" }),
                Command::Identify
                | Command::Limits
                | Command::Detector
                | Command::Status
                | Command::Home
                | Command::Stop
                | Command::Lamp
                | Command::Read => {}
            }
        }
        Frame::Reply { tag, outcome } => match outcome {
            Outcome::Ok(fields) => {
                let _ = write!(s, "{tag} OK");
                write_fields(fields, s);
            }
            Outcome::Err { code, text } => {
                let _ = write!(s, "{tag} ERR {code}");
                if !text.is_empty() {
                    s.push(' ');
                    s.push_str(text);
                }
            }
        },
        Frame::Event(ev) => {
            s.push_str("! ");
            match ev {
                Event::Reset => s.push_str("RESET"),
                Event::MoveDone(p) => {
                    s.push_str("MOVED");
                    write_axes(p, s);
                }
                Event::Limit(ax) => {
                    let _ = write!(s, "LIMIT {}", ax.code());
                }
                Event::Fault { code, text } => {
                    let _ = write!(s, "FAULT {code}");
                    if !text.is_empty() {
                        s.push(' ');
                        s.push_str(text);
                    }
                }
                Event::SweepEnd {
                    plan,
                    segment,
                    count,
                } => {
                    let _ = write!(s, "END {plan} {segment} {count}");
                }
                Event::Throttle { segment } => {
                    let _ = write!(s, "THROTTLE {segment}");
                }
            }
        }
        Frame::Sample(f) => {
            let _ = write!(
                s,
                "S {} {} {} {} {} {} {} {} {}",
                f.seq,
                f.segment,
                f.index,
                f.time_us,
                f.det_theta_mdeg,
                f.det_phi_mdeg,
                f.centicounts,
                f.range,
                status_char(f.status)
            );
        }
    }
}

/// Makes free text safe for a line: printable ASCII only, no `*` (the CRC marker), bounded.
pub fn sanitize_text(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_ascii_graphic() && c != '*' {
                c
            } else {
                ' '
            }
        })
        .take(100)
        .collect::<String>()
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
}

/// Makes a field value safe: printable ASCII without `=`, `*` or spaces.
pub fn sanitize_value(v: &str) -> String {
    let s: String = v
        .chars()
        .map(|c| {
            if c.is_ascii_graphic() && c != '=' && c != '*' {
                c
            } else {
                '_'
            }
        })
        .take(MAX_LINE / 2)
        .collect();
    if s.is_empty() {
        "-".to_string()
    } else {
        s
    }
}

// ---------------------------------------------------------------------------------------------
// Decoding

/// Decodes one line (terminator optional, a trailing `\r` ignored).
///
/// The result tells whether the line carried a valid CRC suffix, so a driver with CRC enabled
/// can reject unprotected lines.
pub fn decode_line(line: &[u8]) -> Result<(Frame, bool), DecodeError> {
    let mut line = line;
    if line.len() > MAX_LINE {
        return Err(DecodeError::TooLong);
    }
    while let Some((&last, rest)) = line.split_last() {
        if last == b'\n' || last == b'\r' {
            line = rest;
        } else {
            break;
        }
    }
    if !line.iter().all(|b| (0x20..0x7f).contains(b)) {
        return Err(DecodeError::NotAscii);
    }
    // Checked ASCII above, so this cannot fail; the fallback keeps decoding total anyway.
    let text = std::str::from_utf8(line).map_err(|_| DecodeError::NotAscii)?;
    let (body, has_crc) = match text.rfind('*') {
        Some(pos) => {
            let (body, suffix) = (&text[..pos], &text[pos + 1..]);
            if suffix.len() != 4 || !suffix.bytes().all(|b| b.is_ascii_hexdigit()) {
                return Err(DecodeError::BadChecksumSuffix);
            }
            let stated =
                u16::from_str_radix(suffix, 16).map_err(|_| DecodeError::BadChecksumSuffix)?;
            let computed = crc16(body.as_bytes());
            if stated != computed {
                return Err(DecodeError::Checksum { stated, computed });
            }
            (body, true)
        }
        None => (text, false),
    };
    let toks: Vec<&str> = body.split(' ').filter(|t| !t.is_empty()).collect();
    let Some(&first) = toks.first() else {
        return Err(DecodeError::Empty);
    };
    let frame = match first {
        "S" => Frame::Sample(decode_sample(&toks[1..])?),
        "!" => Frame::Event(decode_event(&toks[1..])?),
        t if t.bytes().all(|b| b.is_ascii_digit()) => {
            let tag: u32 = num(t, "tag")?;
            let Some(&verb) = toks.get(1) else {
                return Err(DecodeError::Missing("verb".into()));
            };
            match verb {
                "OK" => Frame::Reply {
                    tag,
                    outcome: Outcome::Ok(decode_fields(&toks[2..])?),
                },
                "ERR" => {
                    let code = toks
                        .get(2)
                        .ok_or_else(|| DecodeError::Missing("code".into()))?;
                    let code = ErrorCode::parse(code).ok_or_else(|| DecodeError::BadField {
                        field: "code".into(),
                        detail: format!("unknown error code {code:?}"),
                    })?;
                    Frame::Reply {
                        tag,
                        outcome: Outcome::Err {
                            code,
                            text: toks[3..].join(" "),
                        },
                    }
                }
                _ => Frame::Request {
                    tag,
                    cmd: decode_command(verb, &toks[2..])?,
                },
            }
        }
        _ => return Err(DecodeError::Unrecognised),
    };
    Ok((frame, has_crc))
}

fn num<T: std::str::FromStr>(s: &str, field: &str) -> Result<T, DecodeError> {
    s.parse().map_err(|_| DecodeError::BadField {
        field: field.to_string(),
        detail: format!("{s:?} is not a valid number"),
    })
}

fn finite(s: &str, field: &str) -> Result<f64, DecodeError> {
    let v: f64 = num(s, field)?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(DecodeError::BadField {
            field: field.to_string(),
            detail: "not finite".into(),
        })
    }
}

fn decode_fields(toks: &[&str]) -> Result<Vec<Field>, DecodeError> {
    toks.iter()
        .map(|t| match t.split_once('=') {
            Some((k, v)) if !k.is_empty() && !v.is_empty() && !v.contains('=') => {
                Ok((k.to_string(), v.to_string()))
            }
            _ => Err(DecodeError::BadField {
                field: t.to_string(),
                detail: "expected key=value".into(),
            }),
        })
        .collect()
}

/// Looks up `key` in fields.
pub fn field<'a>(fields: &'a [Field], key: &str) -> Result<&'a str, DecodeError> {
    fields
        .iter()
        .find(|(k, _)| k == key)
        .map(|(_, v)| v.as_str())
        .ok_or_else(|| DecodeError::Missing(key.to_string()))
}

/// Looks up a finite number.
pub fn field_f64(fields: &[Field], key: &str) -> Result<f64, DecodeError> {
    finite(field(fields, key)?, key)
}

/// Looks up an integer.
pub fn field_u64(fields: &[Field], key: &str) -> Result<u64, DecodeError> {
    num(field(fields, key)?, key)
}

fn decode_axes(toks: &[&str]) -> Result<AxisPositions, DecodeError> {
    let fields = decode_fields(toks)?;
    let mut a = [0.0; 4];
    for ax in Axis::ALL {
        a[ax.index()] = field_f64(&fields, ax.code())?;
    }
    Ok(AxisPositions::from_array(a))
}

fn arg<'a>(toks: &[&'a str], i: usize, name: &str) -> Result<&'a str, DecodeError> {
    toks.get(i)
        .copied()
        .ok_or_else(|| DecodeError::Missing(name.to_string()))
}

fn no_more(toks: &[&str], n: usize) -> Result<(), DecodeError> {
    match toks.get(n) {
        None => Ok(()),
        Some(t) => Err(DecodeError::BadField {
            field: t.to_string(),
            detail: "unexpected extra argument".into(),
        }),
    }
}

fn decode_command(verb: &str, toks: &[&str]) -> Result<Command, DecodeError> {
    let simple = |c: Command| no_more(toks, 0).map(|_| c);
    match verb {
        "ID?" => simple(Command::Identify),
        "LIMITS?" => simple(Command::Limits),
        "DET?" => simple(Command::Detector),
        "STATUS?" => simple(Command::Status),
        "HOME" => simple(Command::Home),
        "STOP" => simple(Command::Stop),
        "LAMP?" => simple(Command::Lamp),
        "READ" => simple(Command::Read),
        "MOVE" => Ok(Command::Move(decode_axes(toks)?)),
        "SHUTTER" => {
            no_more(toks, 1)?;
            match arg(toks, 0, "state")? {
                "open" => Ok(Command::Shutter(true)),
                "closed" => Ok(Command::Shutter(false)),
                o => Err(DecodeError::BadField {
                    field: "state".into(),
                    detail: format!("{o:?} is not open|closed"),
                }),
            }
        }
        "RANGE" => {
            no_more(toks, 1)?;
            match arg(toks, 0, "range")? {
                "auto" => Ok(Command::Range(RangeMode::Auto)),
                r => Ok(Command::Range(RangeMode::Fixed(num(r, "range")?))),
            }
        }
        "INT" => {
            no_more(toks, 1)?;
            Ok(Command::Integration(finite(arg(toks, 0, "ms")?, "ms")?))
        }
        "CRC" => {
            no_more(toks, 1)?;
            match arg(toks, 0, "state")? {
                "on" => Ok(Command::Crc(true)),
                "off" => Ok(Command::Crc(false)),
                o => Err(DecodeError::BadField {
                    field: "state".into(),
                    detail: format!("{o:?} is not on|off"),
                }),
            }
        }
        "RESEND" => {
            no_more(toks, 2)?;
            Ok(Command::Resend {
                seq: num(arg(toks, 0, "seq")?, "seq")?,
                count: num(arg(toks, 1, "count")?, "count")?,
            })
        }
        "SWEEP" => {
            let f = decode_fields(toks)?;
            Ok(Command::Sweep(SweepCmd {
                plan: field_u64(&f, "plan")?,
                segment: num(field(&f, "seg")?, "seg")?,
                path: SweepSegment {
                    from: DetectorPos {
                        theta: field_f64(&f, "t0")?,
                        phi: field_f64(&f, "p0")?,
                    },
                    to: DetectorPos {
                        theta: field_f64(&f, "t1")?,
                        phi: field_f64(&f, "p1")?,
                    },
                    speed_deg_s: field_f64(&f, "v")?,
                },
                rate_hz: field_f64(&f, "rate")?,
                start: num(field(&f, "start")?, "start")?,
                seq0: field_u64(&f, "seq")?,
            }))
        }
        v => Err(DecodeError::UnknownVerb(v.to_string())),
    }
}

fn decode_event(toks: &[&str]) -> Result<Event, DecodeError> {
    let name = arg(toks, 0, "event")?;
    let rest = &toks[1..];
    match name {
        "RESET" => no_more(rest, 0).map(|_| Event::Reset),
        "MOVED" => Ok(Event::MoveDone(decode_axes(rest)?)),
        "LIMIT" => {
            no_more(rest, 1)?;
            let a = arg(rest, 0, "axis")?;
            Axis::from_code(a)
                .map(Event::Limit)
                .ok_or_else(|| DecodeError::BadField {
                    field: "axis".into(),
                    detail: format!("unknown axis {a:?}"),
                })
        }
        "FAULT" => {
            let c = arg(rest, 0, "code")?;
            let code = ErrorCode::parse(c).ok_or_else(|| DecodeError::BadField {
                field: "code".into(),
                detail: format!("unknown error code {c:?}"),
            })?;
            Ok(Event::Fault {
                code,
                text: rest[1..].join(" "),
            })
        }
        "END" => {
            no_more(rest, 3)?;
            Ok(Event::SweepEnd {
                plan: num(arg(rest, 0, "plan")?, "plan")?,
                segment: num(arg(rest, 1, "seg")?, "seg")?,
                count: num(arg(rest, 2, "count")?, "count")?,
            })
        }
        "THROTTLE" => {
            no_more(rest, 1)?;
            Ok(Event::Throttle {
                segment: num(arg(rest, 0, "seg")?, "seg")?,
            })
        }
        other => Err(DecodeError::BadField {
            field: "event".into(),
            detail: format!("unknown event {other:?}"),
        }),
    }
}

fn decode_sample(t: &[&str]) -> Result<SampleFrame, DecodeError> {
    no_more(t, 9)?;
    let status = match arg(t, 8, "status")? {
        "o" => SampleStatus::Ok,
        "s" => SampleStatus::Saturated,
        "b" => SampleStatus::Blind,
        o => {
            return Err(DecodeError::BadField {
                field: "status".into(),
                detail: format!("{o:?} is not o|s|b"),
            })
        }
    };
    Ok(SampleFrame {
        seq: num(arg(t, 0, "seq")?, "seq")?,
        segment: num(arg(t, 1, "seg")?, "seg")?,
        index: num(arg(t, 2, "idx")?, "idx")?,
        time_us: num(arg(t, 3, "time")?, "time")?,
        det_theta_mdeg: num(arg(t, 4, "dt")?, "dt")?,
        det_phi_mdeg: num(arg(t, 5, "dp")?, "dp")?,
        centicounts: num(arg(t, 6, "counts")?, "counts")?,
        range: num(arg(t, 7, "range")?, "range")?,
        status,
    })
}

// ---------------------------------------------------------------------------------------------
// Framing

/// Cuts a byte stream into lines of at most [`MAX_LINE`] bytes.
///
/// An over-long line is reported once as [`DecodeError::TooLong`] and its bytes are skipped up
/// to the next `\n`, so one bad line never desynchronises the stream.
#[derive(Debug, Default)]
pub struct LineBuffer {
    buf: Vec<u8>,
    overflow: bool,
}

impl LineBuffer {
    pub fn new() -> LineBuffer {
        LineBuffer::default()
    }

    /// Feeds bytes; calls `out` with each complete line (without the `\n`) or a length error.
    pub fn push(&mut self, bytes: &[u8], mut out: impl FnMut(Result<&[u8], DecodeError>)) {
        for &b in bytes {
            if b == b'\n' {
                if self.overflow {
                    self.overflow = false;
                } else {
                    out(Ok(&self.buf));
                }
                self.buf.clear();
            } else if !self.overflow {
                if self.buf.len() + 1 >= MAX_LINE {
                    self.overflow = true;
                    self.buf.clear();
                    out(Err(DecodeError::TooLong));
                } else {
                    self.buf.push(b);
                }
            }
        }
    }
}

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
