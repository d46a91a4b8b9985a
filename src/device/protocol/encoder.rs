//! Frames to text: one line per frame, with the optional CRC suffix.

use super::*;
use std::fmt::Write as _;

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
        Frame::Request { tag, cmd } => write_request(*tag, cmd, s),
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
        Frame::Event(ev) => write_event(ev, s),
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

/// `TAG VERB args...`
fn write_request(tag: u32, cmd: &Command, s: &mut String) {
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

/// `! NAME args...`
fn write_event(ev: &Event, s: &mut String) {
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
