//! Text to frames: one line at a time, total (every byte string gives a frame or an error).

use super::*;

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
