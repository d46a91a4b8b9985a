//! The streaming pab-opto reader (see the module docs of [`super`] for the semantics).

use super::error::{ErrorKind, PabOptoError};
use super::header::{Header, Soft, ValueFormat};
use crate::bsdf::geom::{Angles, Component, Dir, Hemisphere, Side};
use crate::bsdf::measured::{IncidentSet, Sample};
use serde::{Deserialize, Serialize};
use std::io::BufRead;

/// How to treat a raw detector-signal file (`#format: theta phi [uA]`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum RawHandling {
    /// Refuse raw files (what `pabopto2bsdf` does), with an error listing the calibrations.
    #[default]
    Reject,
    /// Keep raw values in the detector's unit (BSDF = raw / |cos θout|) for the caller to
    /// calibrate on the parsed file ([`super::calibration::calibrate`]).
    Uncalibrated,
}

/// Reader options.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ReadOptions {
    /// RADIANCE's `pabopto2bsdf -t`: (θ, φ) → (180 − θ, 360 − φ) before the upphi rotation.
    pub flip: bool,
    /// Raw detector files: reject, or keep raw for [`super::calibration`].
    pub raw: RawHandling,
}

/// Something the reader accepted but the user should hear about.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Warning {
    /// `#datapoints_in_file` disagrees with the data actually read.
    DatapointsMismatch { declared: u64, actual: u64 },
    /// Points at an outgoing theta of exactly 90 (the horizon) were dropped.
    DroppedHorizon { count: usize, first_line: u64 },
    /// A Mountain key whose value is not a number was ignored.
    UnparsableKey {
        line: u64,
        key: String,
        text: String,
    },
}

impl std::fmt::Display for Warning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Warning::DatapointsMismatch { declared, actual } => write!(
                f,
                "#datapoints_in_file says {declared} but the file has {actual} data points"
            ),
            Warning::DroppedHorizon { count, first_line } => write!(
                f,
                "dropped {count} data point(s) at outgoing theta 90 (first on line {first_line})"
            ),
            Warning::UnparsableKey { line, key, text } => {
                write!(f, "line {line}: #{key} `{text}` is not a number; ignored")
            }
        }
    }
}

/// The result of reading one pab-opto file.
#[derive(Clone, Debug, PartialEq)]
pub struct PabOpto {
    /// The samples, in RADIANCE coordinates, values in BSDF (1/sr); a raw export read
    /// [`RawHandling::Uncalibrated`] holds raw / |cos θout| until it is calibrated.
    pub set: IncidentSet,
    pub header: Header,
    pub warnings: Vec<Warning>,
}

/// Reads a pab-opto file from a string (see [`read`]).
pub fn read_str(text: &str, file: &str, opts: &ReadOptions) -> Result<PabOpto, PabOptoError> {
    read(text.as_bytes(), file, opts)
}

/// Reads one pab-opto file, streaming. `file` names the input in errors.
pub fn read<R: BufRead>(
    mut input: R,
    file: &str,
    opts: &ReadOptions,
) -> Result<PabOpto, PabOptoError> {
    let err = |line: u64, kind: ErrorKind| PabOptoError {
        file: file.to_string(),
        line,
        kind,
    };
    let mut header = Header::default();
    let mut warnings = Vec::new();
    let mut buf: Vec<u8> = Vec::with_capacity(256);
    let mut line: u64 = 0;
    let mut data: Option<DataState> = None;

    loop {
        buf.clear();
        let n = input
            .read_until(b'\n', &mut buf)
            .map_err(|e| err(line + 1, ErrorKind::Io(e.to_string())))?;
        if n == 0 {
            break;
        }
        line += 1;
        let mut bytes = &buf[..];
        while let Some((&last, rest)) = bytes.split_last() {
            if last == b'\n' || last == b'\r' {
                bytes = rest;
            } else {
                break;
            }
        }
        if let Some(st) = data.as_mut() {
            if bytes.first() == Some(&b'#') {
                return Err(err(
                    line,
                    ErrorKind::HeaderAfterData {
                        data_start: st.start_line,
                    },
                ));
            }
            st.line(bytes, line, opts).map_err(|k| err(line, k))?;
            continue;
        }
        if let Some(rest) = bytes.strip_prefix(b"#") {
            let text = String::from_utf8_lossy(rest);
            match header.apply(&text, line).map_err(|k| err(line, k))? {
                Soft::None => {}
                Soft::Unparsable { key, text } => warnings.push(Warning::UnparsableKey {
                    line,
                    key: key.to_string(),
                    text,
                }),
            }
            continue;
        }
        // First non-header line: the header is complete.
        let mut st = DataState::new(&header, line, opts).map_err(|k| err(line, k))?;
        st.line(bytes, line, opts).map_err(|k| err(line, k))?;
        data = Some(st);
    }

    let Some(st) = data else {
        // Header only (or empty): report what is missing first, as the data would need it.
        DataState::new(&header, line, opts).map_err(|k| err(line, k))?;
        return Err(err(line, ErrorKind::NoData));
    };
    st.finish(header, warnings).map_err(|k| err(line, k))
}

/// Applies the optional flip and RADIANCE's upphi rotation to angles as written.
fn transform(a: Angles, flip: bool, upphi: f64) -> Angles {
    let (theta, phi) = if flip {
        (180.0 - a.theta, 360.0 - a.phi)
    } else {
        (a.theta, a.phi)
    };
    Angles::new(theta, phi + 90.0 - upphi)
}

/// What the value column becomes while reading.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Conversion {
    /// BSDF = value.
    Bsdf,
    /// BSDF = value / |cos θout| (DSF files, and raw files kept raw).
    Dsf,
}

struct DataState {
    start_line: u64,
    incident: Dir,
    source: Side,
    upphi: f64,
    values: usize,
    conversion: Conversion,
    detector: Option<(Side, u64)>,
    samples: Vec<Sample>,
    negative: usize,
    horizon: usize,
    horizon_first: u64,
    /// The last outgoing theta (degrees, after the transform) and its sine and cosine:
    /// pgII paths hold theta for whole rings, so most lines reuse them (bit for bit what
    /// [`Angles::dir`] computes).
    last_theta: Option<(u64, f64, f64)>,
}

impl DataState {
    /// Checks the completed header and prepares for data.
    fn new(h: &Header, line: u64, opts: &ReadOptions) -> Result<DataState, ErrorKind> {
        let format = h.format.as_ref().ok_or(ErrorKind::MissingFormat)?;
        let written = h
            .incident_as_written()
            .ok_or(ErrorKind::MissingIncidentAngle)?;
        let conversion = match (format, opts.raw) {
            (ValueFormat::Bsdf, _) => Conversion::Bsdf,
            (ValueFormat::Dsf, _) => Conversion::Dsf,
            (ValueFormat::Raw { .. }, RawHandling::Uncalibrated) => Conversion::Dsf,
            (ValueFormat::Raw { unit }, RawHandling::Reject) => {
                return Err(ErrorKind::RawNeedsCalibration {
                    unit: unit.clone(),
                    hint: if h.front_integral.is_some() {
                        " (this file has one)"
                    } else {
                        " (this file has none)"
                    },
                })
            }
        };
        let a = transform(written, opts.flip, h.upphi);
        if !(0.0..=180.0).contains(&a.theta) {
            return Err(ErrorKind::IncidentThetaRange(a.theta));
        }
        Ok(DataState {
            start_line: line,
            incident: a.dir(),
            // RADIANCE: input_orient = 1 - 2*(theta > 90).
            source: if a.theta > 90.0 {
                Side::Back
            } else {
                Side::Front
            },
            upphi: h.upphi,
            values: h.colorimetry.values(),
            conversion,
            detector: None,
            samples: Vec::new(),
            negative: 0,
            horizon: 0,
            horizon_first: 0,
            last_theta: None,
        })
    }

    /// Parses one data line.
    fn line(&mut self, bytes: &[u8], line: u64, opts: &ReadOptions) -> Result<(), ErrorKind> {
        let text = std::str::from_utf8(bytes).map_err(|_| ErrorKind::BadNumber {
            field: "line",
            text: String::from_utf8_lossy(bytes).into_owned(),
        })?;
        let expected = 2 + self.values;
        let mut nums = [0.0f64; 5];
        let mut found = 0;
        for word in text.split_ascii_whitespace() {
            if found < expected {
                let field = match found {
                    0 => "theta",
                    1 => "phi",
                    _ if self.values == 1 => "value",
                    2 => "X",
                    3 => "Y",
                    _ => "Z",
                };
                let v = word.parse::<f64>().map_err(|_| ErrorKind::BadNumber {
                    field,
                    text: word.to_string(),
                })?;
                if !v.is_finite() {
                    return Err(ErrorKind::NotFinite { field, value: v });
                }
                nums[found] = v;
            }
            found += 1;
        }
        if found == 0 {
            return Ok(()); // blank line
        }
        if found != expected {
            return Err(ErrorKind::WrongValueCount {
                expected,
                found,
                values: if self.values == 1 { "value" } else { "X Y Z" },
            });
        }
        let value = if self.values == 1 { nums[2] } else { nums[3] };
        let a = transform(Angles::new(nums[0], nums[1]), opts.flip, self.upphi);
        if !(0.0..=180.0).contains(&a.theta) {
            return Err(ErrorKind::OutgoingThetaRange(a.theta));
        }
        if a.theta == 90.0 {
            if self.horizon == 0 {
                self.horizon_first = line;
            }
            self.horizon += 1;
            return Ok(());
        }
        let side = if a.theta > 90.0 {
            Side::Back
        } else {
            Side::Front
        };
        match self.detector {
            None => self.detector = Some((side, line)),
            Some((d, first_line)) if d != side => {
                return Err(ErrorKind::MixedSides {
                    expected: d.as_str(),
                    found: side.as_str(),
                    theta: a.theta,
                    first_line,
                })
            }
            Some(_) => {}
        }
        let outgoing = self.dir_of(a);
        if value < 0.0 {
            self.negative += 1;
        }
        let bsdf = match self.conversion {
            Conversion::Bsdf => value,
            Conversion::Dsf => value / outgoing.z().abs(),
        };
        if !bsdf.is_finite() {
            return Err(ErrorKind::NotFinite {
                field: "BSDF (value / |cos theta|)",
                value: bsdf,
            });
        }
        self.samples.push(Sample {
            outgoing,
            value: bsdf,
        });
        Ok(())
    }

    /// `a.dir()`, with theta's sine and cosine reused from the previous line when theta is
    /// the same.
    fn dir_of(&mut self, a: Angles) -> Dir {
        let bits = a.theta.to_bits();
        let (st, ct) = match self.last_theta {
            Some((b, st, ct)) if b == bits => (st, ct),
            _ => {
                let (st, ct) = a.theta.to_radians().sin_cos();
                self.last_theta = Some((bits, st, ct));
                (st, ct)
            }
        };
        let (sp, cp) = a.phi.to_radians().sin_cos();
        Dir::from_unit(glam::DVec3::new(st * cp, st * sp, ct))
    }

    fn finish(self, mut header: Header, mut warnings: Vec<Warning>) -> Result<PabOpto, ErrorKind> {
        let Some((detector, _)) = self.detector else {
            return Err(ErrorKind::NoData);
        };
        header.data_points = self.samples.len();
        header.negative_values = self.negative;
        if let Some(declared) = header.datapoints_in_file {
            let actual = (self.samples.len() + self.horizon) as u64;
            if declared != actual {
                warnings.push(Warning::DatapointsMismatch { declared, actual });
            }
        }
        if self.horizon > 0 {
            warnings.push(Warning::DroppedHorizon {
                count: self.horizon,
                first_line: self.horizon_first,
            });
        }
        let kind = if detector == self.source {
            Hemisphere::Reflection
        } else {
            Hemisphere::Transmission
        };
        Ok(PabOpto {
            set: IncidentSet {
                incident: self.incident,
                component: Component::new(self.source, kind),
                samples: self.samples,
                label: header.sample_name.clone(),
            },
            header,
            warnings,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Read;

    const OPTS: ReadOptions = ReadOptions {
        flip: false,
        raw: RawHandling::Reject,
    };

    fn head(extra: &str) -> String {
        format!("#sample_name \"t\"\n#format: theta phi BSDF\n#intheta 20\n#inphi 0\n{extra}")
    }

    fn err_of(text: &str, opts: &ReadOptions) -> PabOptoError {
        match read_str(text, "f.txt", opts) {
            Err(e) => e,
            Ok(p) => panic!("expected an error, got {} samples", p.set.len()),
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn reused_theta_gives_the_same_vectors_as_angles_dir() {
        let mut text = head("");
        let mut expected = Vec::new();
        for t in [0.0, 1.5, 1.5, 1.5, 37.25, 37.25, 89.999, 12.0] {
            for p in [0.0, 5.714285714285714, 359.1780821917808] {
                text += &format!("{t} {p} 0.5\n");
                expected.push(transform(Angles::new(t, p), false, 0.0).dir());
            }
        }
        let p = read_str(&text, "t.txt", &OPTS).unwrap();
        assert_eq!(p.set.samples.len(), expected.len());
        for (s, e) in p.set.samples.iter().zip(&expected) {
            assert_eq!(s.outgoing.vec().to_array(), e.vec().to_array());
        }
    }

    #[test]
    fn plain_bsdf_file() {
        let t =
            "#sample_name \"white\"\n#format: theta phi BSDF\n#upphi 90\n#intheta 30\n#inphi 45\n\
                 10 20 0.5\n\n  70\t300   0.25\r\n";
        let p = read_str(t, "w.txt", &OPTS).unwrap();
        assert_eq!(
            p.set.component,
            Component::new(Side::Front, Hemisphere::Reflection)
        );
        assert_eq!(p.set.label.as_deref(), Some("white"));
        let a = p.set.incident.angles();
        assert!(close(a.theta, 30.0) && close(a.phi, 45.0));
        let o = p.set.samples[1].outgoing.angles();
        assert!(close(o.theta, 70.0) && close(o.phi, 300.0));
        assert_eq!(p.set.samples[1].value, 0.25);
        assert_eq!(p.header.data_points, 2);
        assert!(p.warnings.is_empty());
    }

    /// The angle transform, written out as RADIANCE's `pabopto2bsdf` applies it:
    /// optional flip, then phi += 90 - upphi, for incident and outgoing alike.
    #[test]
    fn flip_and_upphi_transform_as_radiance() {
        for (flip, upphi) in [(false, 0.0), (false, 90.0), (true, 0.0), (true, 30.0)] {
            let t = format!(
                "#format: theta phi BSDF\n#upphi {upphi}\n#intheta 35\n#inphi 10\n50 200 1\n"
            );
            let opts = ReadOptions {
                flip,
                raw: RawHandling::Reject,
            };
            let p = read_str(&t, "x", &opts).unwrap();
            let rad = |th: f64, ph: f64| {
                let (th, ph) = if flip {
                    (180.0 - th, 360.0 - ph)
                } else {
                    (th, ph)
                };
                Angles::new(th, ph + 90.0 - upphi).dir()
            };
            let i = rad(35.0, 10.0);
            let o = rad(50.0, 200.0);
            assert!(p.set.incident.angle_to(i) < 1e-12);
            assert!(p.set.samples[0].outgoing.angle_to(o) < 1e-12);
            // Flipped: the source moves to the back, the detector too: still reflection.
            let src = if flip { Side::Back } else { Side::Front };
            assert_eq!(p.set.component, Component::new(src, Hemisphere::Reflection));
        }
        // upphi 0 (the default) turns phi by +90.
        let p = read_str(
            "#format: theta phi BSDF\n#intheta 0\n#inphi 0\n40 0 1\n",
            "x",
            &OPTS,
        )
        .unwrap();
        let o = p.set.samples[0].outgoing.angles();
        assert!(close(o.phi, 90.0), "{o}");
    }

    #[test]
    fn components_from_incident_and_first_point() {
        let cases = [
            (20.0, 50.0, Side::Front, Hemisphere::Reflection),
            (20.0, 130.0, Side::Front, Hemisphere::Transmission),
            (160.0, 130.0, Side::Back, Hemisphere::Reflection),
            (160.0, 50.0, Side::Back, Hemisphere::Transmission),
        ];
        for (ti, to, src, kind) in cases {
            let t = format!("#format: theta phi BSDF\n#incident_angle {ti} 0\n{to} 10 1\n");
            let p = read_str(&t, "x", &OPTS).unwrap();
            assert_eq!(p.set.component, Component::new(src, kind), "{ti} {to}");
        }
    }

    #[test]
    fn dsf_converts_to_bsdf_and_xyz_uses_y() {
        let t = "#format: theta phi DSF\n#intheta 0\n#inphi 0\n60 0 0.5\n120 0 0.5\n";
        // 120 after 60 mixes sides; check the first alone.
        let e = err_of(t, &OPTS);
        assert_eq!(e.line, 5);
        assert!(matches!(
            e.kind,
            ErrorKind::MixedSides { first_line: 4, .. }
        ));
        let t = "#format: theta phi DSF\n#intheta 0\n#inphi 0\n60 0 0.5\n";
        let p = read_str(t, "x", &OPTS).unwrap();
        assert!((p.set.samples[0].value - 1.0).abs() < 1e-12);
        // Keeping raw files raw changes nothing for a calibrated file.
        let keep = ReadOptions {
            flip: false,
            raw: RawHandling::Uncalibrated,
        };
        let p = read_str(t, "x", &keep).unwrap();
        assert!((p.set.samples[0].value - 1.0).abs() < 1e-12);
        assert!(p.warnings.is_empty());
        let t = "#format: theta phi BSDF\n#colorimetry: CIE-XYZ\n#intheta 0\n#inphi 0\n60 0 0.1 0.2 0.3\n";
        let p = read_str(t, "x", &OPTS).unwrap();
        assert_eq!(p.set.samples[0].value, 0.2);
        let e = err_of(
            "#format: theta phi BSDF\n#colorimetry: CIE-XYZ\n#intheta 0\n#inphi 0\n60 0 0.1\n",
            &OPTS,
        );
        assert_eq!(e.line, 5);
        assert!(matches!(
            e.kind,
            ErrorKind::WrongValueCount {
                expected: 5,
                found: 3,
                ..
            }
        ));
    }

    #[test]
    fn errors_name_file_and_line() {
        let cases: Vec<(String, u64, &str)> = vec![
            ("#intheta 0\n#inphi 0\n10 0 1\n".into(), 3, "no `#format:`"),
            (
                "#format: theta phi BSDF\n#inphi 0\n10 0 1\n".into(),
                3,
                "no incident angle",
            ),
            ("#format: theta phi XYZ\n".into(), 1, "unknown format"),
            (head("10 0 1\n10 0 1 4\n"), 6, "expected 3 numbers"),
            (head("10 0\n"), 5, "expected 3 numbers"),
            (head("10 0 1\n10 x 1\n"), 6, "phi `x`"),
            (head("10 0 NaN\n"), 5, "value is NaN"),
            (head("10 inf 1\n"), 5, "phi is inf"),
            (head("10 0 1\n#late\n"), 6, "header line after the data"),
            (head("200 0 1\n"), 5, "outgoing theta 200"),
            (head(""), 4, "no data"),
            (head("10 0 1\n95 0 1\n"), 6, "back side"),
            (
                "#format: theta phi BSDF\n#intheta 1e999\n".into(),
                2,
                "not a number",
            ),
            (
                "#format: theta phi BSDF\n#intheta 190\n#inphi 0\n10 0 1\n".into(),
                4,
                "incident theta 190",
            ),
            ("".into(), 0, "no `#format:`"),
        ];
        for (text, line, needle) in cases {
            let e = err_of(&text, &OPTS);
            let msg = e.to_string();
            assert_eq!(e.file, "f.txt");
            assert_eq!(e.line, line, "{msg}");
            assert!(msg.starts_with(&format!("f.txt:{line}: ")), "{msg}");
            assert!(msg.contains(needle), "{msg} lacks {needle}");
        }
    }

    #[test]
    fn horizon_points_are_dropped_and_reported() {
        let t = "#format: theta phi BSDF\n#intheta 0\n#inphi 0\n#datapoints_in_file 7\n90 0 1\n10 0 1\n90 5 1\n";
        let p = read_str(t, "x", &OPTS).unwrap();
        assert_eq!(p.set.len(), 1);
        assert!(p.warnings.contains(&Warning::DroppedHorizon {
            count: 2,
            first_line: 5
        }));
        assert!(p.warnings.contains(&Warning::DatapointsMismatch {
            declared: 7,
            actual: 3
        }));
    }

    fn raw_text(front_integral: Option<f64>) -> String {
        let mut t = String::from(
            "#sample_name\t\"Mountain export\"\n#measured_at\t2024-05-01 12:00\n#format: theta phi [uA]\n\
             #intheta\t0\n#inphi\t0\n#upphi\t90\n#datapoints_in_file\t99\n",
        );
        if let Some(f) = front_integral {
            t.push_str(&format!("#front_integral\t{f}\n"));
        }
        // A uniform theta-phi grid of a Lambertian DSF = 2 cos(theta) (raw units).
        for it in 0..45 {
            let th = 1.0 + 2.0 * it as f64;
            for ip in 0..72 {
                let ph = 5.0 * ip as f64;
                t.push_str(&format!("{th}\t{ph}\t{}\n", 2.0 * th.to_radians().cos()));
            }
        }
        t
    }

    #[test]
    fn raw_exports_need_an_explicit_choice() {
        let e = err_of(&raw_text(Some(0.8)), &OPTS);
        for choice in ["--beam-signal", "--reference", "--scale", "--relative"] {
            assert!(e.to_string().contains(choice), "{e}");
        }
        assert!(e.to_string().contains("this file has one"), "{e}");
    }

    /// Kept raw: value / |cos θout| in the detector's unit, everything else read as usual.
    #[test]
    fn raw_export_kept_raw() {
        let p = read_str(
            &raw_text(None),
            "m.txt",
            &ReadOptions {
                flip: false,
                raw: RawHandling::Uncalibrated,
            },
        )
        .unwrap();
        // raw = 2 cos -> 2.
        assert!(p.set.samples.iter().all(|s| (s.value - 2.0).abs() < 1e-12));
        assert!(p.warnings.contains(&Warning::DatapointsMismatch {
            declared: 99,
            actual: 3240
        }));
        assert_eq!(p.header.sample_name.as_deref(), Some("Mountain export"));
        assert!(p.header.keys.iter().any(|k| k.key == "measured_at"));
    }

    /// A reader over generated text: the file never exists as a whole, in memory or on disk.
    struct Generated {
        next: usize,
        total: usize,
        pending: Vec<u8>,
        pos: usize,
    }

    impl Read for Generated {
        fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
            if self.pos == self.pending.len() {
                self.pending.clear();
                self.pos = 0;
                if self.next == 0 {
                    self.pending
                        .extend_from_slice(b"#format: theta phi DSF\n#intheta 10\n#inphi 0\n");
                }
                while self.pending.len() < 8192 && self.next < self.total {
                    let k = self.next;
                    let th = 0.5 + (k % 1700) as f64 * 0.05;
                    let ph = (k / 1700) as f64 * 0.3;
                    self.pending.extend_from_slice(
                        format!("{th} {ph} {}\n", 1e-3 * (k % 97) as f64).as_bytes(),
                    );
                    self.next += 1;
                }
            }
            let n = out.len().min(self.pending.len() - self.pos);
            out[..n].copy_from_slice(&self.pending[self.pos..self.pos + n]);
            self.pos += n;
            Ok(n)
        }
    }

    #[test]
    fn streams_a_large_generated_file() {
        let total = 300_000;
        let src = std::io::BufReader::new(Generated {
            next: 0,
            total,
            pending: Vec::new(),
            pos: 0,
        });
        let p = read(src, "gen", &OPTS).unwrap();
        assert_eq!(p.set.len(), total);
        assert_eq!(p.header.data_points, total);
    }

    /// Throughput, not a timed assertion: `cargo test --release --lib
    /// formats::pabopto::read::tests::bench -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn bench_read_throughput() {
        let total = 1_000_000;
        let mut text = Vec::new();
        Generated {
            next: 0,
            total,
            pending: Vec::new(),
            pos: 0,
        }
        .read_to_end(&mut text)
        .unwrap();
        let t = std::time::Instant::now();
        let p = read(&text[..], "gen", &OPTS).unwrap();
        let dt = t.elapsed().as_secs_f64();
        println!(
            "read {} DSF points ({} MB) in {:.0} ms: {:.1} M points/s",
            p.set.len(),
            text.len() / 1_000_000,
            dt * 1e3,
            p.set.len() as f64 / dt / 1e6
        );
    }

    /// Throughput on real files, one core: `GONIO_READ_BENCH="a.txt b.txt" cargo test --release
    /// --lib formats::pabopto::read::tests::bench_read_files -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn bench_read_files() {
        let Ok(list) = std::env::var("GONIO_READ_BENCH") else {
            println!("GONIO_READ_BENCH not set: nothing to read");
            return;
        };
        let texts: Vec<Vec<u8>> = list
            .split_whitespace()
            .map(|f| std::fs::read(f).unwrap())
            .collect();
        for round in 0..3 {
            let t = std::time::Instant::now();
            let n: usize = texts
                .iter()
                .map(|x| read(&x[..], "bench", &OPTS).unwrap().set.len())
                .sum();
            let dt = t.elapsed().as_secs_f64();
            println!(
                "round {round}: {n} samples in {:.1} ms on one core: {:.0} ns per sample",
                dt * 1e3,
                dt * 1e9 / n as f64
            );
        }
    }

    #[test]
    fn io_errors_are_reported_with_the_line() {
        struct Failing(usize);
        impl Read for Failing {
            fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
                if self.0 == 0 {
                    return Err(std::io::Error::other("disk gone"));
                }
                self.0 = 0;
                let t = b"#format: theta phi BSDF\n";
                out[..t.len()].copy_from_slice(t);
                Ok(t.len())
            }
        }
        let e = read(std::io::BufReader::new(Failing(1)), "d", &OPTS).unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.to_string().contains("disk gone"));
    }
}
