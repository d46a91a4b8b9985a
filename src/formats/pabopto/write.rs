//! The pab-opto writer: files that RADIANCE's `pabopto2bsdf` accepts and goniod reads back to
//! the same numbers.

use crate::bsdf::geom::{Dir, Side};
use crate::bsdf::measured::IncidentSet;
use serde::{Deserialize, Serialize};
use std::io::{self, Write};

/// The value column to write.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum WriteFormat {
    /// BSDF, 1/sr: the set's values unchanged, so a read-back is exact.
    #[default]
    Bsdf,
    /// DSF = BSDF · |cos θout| (a read-back divides again: equal to rounding).
    Dsf,
}

/// Header fields to write. The sample name falls back to the set's label.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WriteHeader {
    pub sample_name: Option<String>,
    pub format: WriteFormat,
}

/// What [`write`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct WriteReport {
    /// Data records written.
    pub written: usize,
    /// Records whose outgoing theta was exactly 90 and was moved by [`HORIZON_NUDGE`].
    pub nudged: usize,
}

/// Degrees by which an outgoing theta of exactly 90 is moved toward the set's detector side:
/// `pabopto2bsdf` decides the detector side from `theta > 90` and rejects 90 on the front side.
/// 0.001 degree is a hundredth of the pgII's angular precision.
pub const HORIZON_NUDGE: f64 = 0.001;

/// Writes `set` as one pab-opto file in plain RADIANCE coordinates (`#upphi 90`, so no rotation
/// applies on reading), `#intheta`/`#inphi` for the incident direction, and one record of exactly
/// three numbers per sample: `theta phi value`.
///
/// Numbers use Rust's shortest round-trip formatting, so reading the file back gives bit-equal
/// theta, phi and (for [`WriteFormat::Bsdf`]) values. Quotes and line breaks in the sample name
/// become `'` and spaces, since the name ends at the first `"` in RADIANCE's reader.
///
/// An outgoing theta of exactly 90 is never emitted: it is nudged by [`HORIZON_NUDGE`] toward
/// the set's detector side (89.999 for a front detector, 90.001 for a back one) and counted in
/// [`WriteReport::nudged`]. A non-finite value is an `InvalidData` error.
pub fn write<W: Write>(
    set: &IncidentSet,
    header: &WriteHeader,
    out: &mut W,
) -> io::Result<WriteReport> {
    let name = header
        .sample_name
        .as_deref()
        .or(set.label.as_deref())
        .unwrap_or("goniod");
    let inc = set.incident.angles();
    write_header(out, name, header.format, inc.theta, inc.phi)?;
    let mut report = WriteReport::default();
    let toward = set.component.detector();
    for s in &set.samples {
        if !s.value.is_finite() {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!("sample value {} is not finite", s.value),
            ));
        }
        let (theta, phi, nudged) = outgoing_angles(s.outgoing, toward);
        report.nudged += nudged as usize;
        let v = match header.format {
            WriteFormat::Bsdf => s.value,
            WriteFormat::Dsf => s.value * s.outgoing.z().abs(),
        };
        write_record(out, theta, phi, v)?;
        report.written += 1;
    }
    Ok(report)
}

/// The header goniod writes in every pab-opto file: the sample name (quotes become `'` and line
/// breaks spaces, since the name ends at the first `"` in RADIANCE's reader), the value column,
/// `#upphi 90` (plain RADIANCE coordinates, no rotation on reading) and the incident angles.
pub fn write_header<W: Write>(
    out: &mut W,
    sample_name: &str,
    format: WriteFormat,
    intheta: f64,
    inphi: f64,
) -> io::Result<()> {
    let name: String = sample_name
        .chars()
        .map(|c| match c {
            '"' => '\'',
            '\n' | '\r' => ' ',
            c => c,
        })
        .collect();
    let fmt = match format {
        WriteFormat::Bsdf => "BSDF",
        WriteFormat::Dsf => "DSF",
    };
    writeln!(out, "#sample_name \"{name}\"")?;
    writeln!(out, "#format: theta phi {fmt}")?;
    writeln!(out, "#upphi 90")?;
    writeln!(out, "#intheta {}", num(intheta))?;
    writeln!(out, "#inphi {}", num(inphi))
}

/// One data record, `theta phi value`, each number in its shortest round-trip text.
pub fn write_record<W: Write>(out: &mut W, theta: f64, phi: f64, value: f64) -> io::Result<()> {
    writeln!(out, "{} {} {}", num(theta), num(phi), num(value))
}

/// Theta and phi of an outgoing direction, theta never exactly 90.
fn outgoing_angles(d: Dir, toward: Side) -> (f64, f64, bool) {
    let a = d.angles();
    if a.theta == 90.0 {
        let theta = match toward {
            Side::Front => 90.0 - HORIZON_NUDGE,
            Side::Back => 90.0 + HORIZON_NUDGE,
        };
        (theta, a.phi, true)
    } else {
        (a.theta, a.phi, false)
    }
}

/// Shortest round-trip text: plain for ordinary magnitudes, exponent form for the rest (Rust's
/// `{}` would print 1e-300 with 300 zeros). Both forms are read by C's `strtod`.
fn num(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 || (1e-5..1e15).contains(&a) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

#[cfg(test)]
mod tests {
    use super::super::read::{read_str, ReadOptions};
    use super::*;
    use crate::bsdf::geom::{Angles, Component, Hemisphere};
    use crate::bsdf::measured::Sample;

    fn set(values: &[(f64, f64, f64)], src: Side, kind: Hemisphere) -> IncidentSet {
        IncidentSet {
            incident: Angles::new(if src == Side::Front { 35.0 } else { 145.0 }, 20.0).dir(),
            component: Component::new(src, kind),
            samples: values
                .iter()
                .map(|&(t, p, v)| Sample {
                    outgoing: Angles::new(t, p).dir(),
                    value: v,
                })
                .collect(),
            label: Some("round \"trip\"".into()),
        }
    }

    #[test]
    fn round_trip_is_exact() {
        let s = set(
            &[
                (10.0, 0.0, 0.1),
                (33.3, 123.456, 1.0 / 3.0),
                (60.0, 359.9, 1e-300),
                (89.5, 270.0, -2.5e-7),
                (0.0, 0.0, 12345.678),
            ],
            Side::Front,
            Hemisphere::Reflection,
        );
        let mut buf = Vec::new();
        let r = write(&s, &WriteHeader::default(), &mut buf).unwrap();
        assert_eq!(
            r,
            WriteReport {
                written: 5,
                nudged: 0
            }
        );
        let text = String::from_utf8(buf).unwrap();
        assert!(
            text.starts_with("#sample_name \"round 'trip'\"\n#format: theta phi BSDF\n#upphi 90\n")
        );
        for l in text.lines().filter(|l| !l.starts_with('#')) {
            assert_eq!(l.split(' ').count(), 3, "{l}");
        }
        let back = read_str(&text, "rt", &ReadOptions::default()).unwrap();
        assert_eq!(back.set.component, s.component);
        assert!(back.set.incident.angle_to(s.incident) < 1e-15);
        for (a, b) in back.set.samples.iter().zip(&s.samples) {
            assert_eq!(a.value, b.value);
            assert!(a.outgoing.angle_to(b.outgoing) < 1e-15);
        }
        // The written numbers are themselves reproduced exactly by a second write.
        let mut again = Vec::new();
        write(&back.set, &WriteHeader::default(), &mut again).unwrap();
        let again = String::from_utf8(again).unwrap();
        let nums = |t: &str| -> Vec<f64> {
            t.lines()
                .filter(|l| !l.starts_with('#'))
                .flat_map(|l| {
                    l.split(' ')
                        .map(|w| w.parse::<f64>().unwrap())
                        .collect::<Vec<_>>()
                })
                .collect()
        };
        for (a, b) in nums(&text).iter().zip(nums(&again)) {
            assert!((a - b).abs() <= 1e-12 * a.abs().max(1.0), "{a} {b}");
        }
    }

    #[test]
    fn horizon_is_nudged_toward_the_detector() {
        let front = IncidentSet {
            incident: Dir::FRONT_NORMAL,
            component: Component::new(Side::Front, Hemisphere::Reflection),
            samples: vec![Sample {
                outgoing: Dir::from_xyz(1.0, 0.0, 0.0).unwrap(),
                value: 1.0,
            }],
            label: None,
        };
        let mut buf = Vec::new();
        let r = write(&front, &WriteHeader::default(), &mut buf).unwrap();
        assert_eq!(r.nudged, 1);
        let text = String::from_utf8(buf).unwrap();
        assert!(text.contains("\n89.999 0 1\n"), "{text}");
        let mut back = front.clone();
        back.component = Component::new(Side::Front, Hemisphere::Transmission);
        let mut buf = Vec::new();
        write(&back, &WriteHeader::default(), &mut buf).unwrap();
        assert!(String::from_utf8(buf).unwrap().contains("\n90.001 0 1\n"));
    }

    #[test]
    fn dsf_writes_cosine_weighted_values() {
        let s = set(&[(60.0, 0.0, 0.5)], Side::Back, Hemisphere::Transmission);
        let mut buf = Vec::new();
        let h = WriteHeader {
            sample_name: Some("d".into()),
            format: WriteFormat::Dsf,
        };
        write(&s, &h, &mut buf).unwrap();
        let back = read_str(
            std::str::from_utf8(&buf).unwrap(),
            "d",
            &ReadOptions::default(),
        )
        .unwrap();
        assert_eq!(back.set.component, s.component);
        assert!((back.set.samples[0].value - 0.5).abs() < 1e-15);
        let mut bad = s.clone();
        bad.samples[0].value = f64::NAN;
        assert!(write(&bad, &h, &mut Vec::new()).is_err());
    }

    #[test]
    fn number_format_round_trips() {
        for v in [
            0.0,
            -0.0,
            1e-300,
            5e-324,
            1.0 / 3.0,
            1e20,
            -7.25,
            89.999,
            1e-5,
            9.99e-6,
        ] {
            assert_eq!(num(v).parse::<f64>().unwrap(), v, "{}", num(v));
        }
        assert_eq!(num(1e-300), "1e-300");
        assert_eq!(num(0.25), "0.25");
    }
}
