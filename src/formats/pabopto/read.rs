//! The streaming pab-opto reader (see the module docs of [`super`] for the semantics).

use super::error::{ErrorKind, PabOptoError};
use super::header::{Header, Soft, ValueFormat};
use crate::bsdf::geom::{Angles, Component, Dir, Hemisphere, Side};
use crate::bsdf::measured::{IncidentSet, Sample};
use crate::bsdf::solid_angle::{solid_angle_weights_with, SolidAngleOptions};
use serde::{Deserialize, Serialize};
use std::io::BufRead;

/// How to treat a raw detector-signal file (`#format: theta phi [uA]`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum RawHandling {
    /// Refuse raw files (what `pabopto2bsdf` does), with an error saying what to pass.
    #[default]
    Reject,
    /// value × scale = DSF.
    Scale(f64),
    /// Scale so that ∫ DSF dω equals `#front_integral`. The integral is Σ DSF_k w_k with
    /// uncapped solid-angle weights: each sample stands for its Voronoi cell, so gaps in the
    /// sampling take their nearest samples' values and the weights cover the hemisphere.
    NormaliseToFrontIntegral,
    /// Keep raw values in the detector's unit (BSDF = raw / |cos θout|) for the caller to
    /// calibrate on the parsed file ([`super::calibration::calibrate`]).
    Uncalibrated,
}

/// Reader options.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ReadOptions {
    /// RADIANCE's `pabopto2bsdf -t`: (θ, φ) → (180 − θ, 360 − φ) before the upphi rotation.
    pub flip: bool,
    /// Raw detector files: reject, scale or normalise.
    pub raw: RawHandling,
}

/// How the values in the result were calibrated.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Calibration {
    /// The file already held DSF or BSDF values.
    AsMeasured,
    /// Raw values multiplied by the caller's scale to give DSF.
    Scaled { scale: f64 },
    /// Raw values scaled so that Σ DSF_k w_k = `front_integral`, where w_k are the samples'
    /// solid-angle weights (summing to `solid_angle` sr).
    Normalised {
        front_integral: f64,
        /// Σ raw_k w_k before scaling.
        raw_integral: f64,
        scale: f64,
        solid_angle: f64,
    },
}

impl Calibration {
    /// One line for a CLI to print.
    pub fn note(&self) -> String {
        match self {
            Calibration::AsMeasured => "values used as measured (DSF/BSDF file)".to_string(),
            Calibration::Scaled { scale } => {
                format!("raw values scaled by {scale} (given) to DSF")
            }
            Calibration::Normalised {
                front_integral,
                raw_integral,
                scale,
                solid_angle,
            } => format!(
                "raw values normalised to #front_integral {front_integral}: raw integral \
                 {raw_integral} over {solid_angle:.4} sr, scale {scale}"
            ),
        }
    }
}

/// Something the reader accepted but the user should hear about.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Warning {
    /// `#datapoints_in_file` disagrees with the data actually read.
    DatapointsMismatch { declared: u64, actual: u64 },
    /// Points at an outgoing theta of exactly 90 (the horizon) were dropped.
    DroppedHorizon { count: usize, first_line: u64 },
    /// A raw-calibration option was given for a file that is already DSF/BSDF; it was not used.
    CalibrationIgnored,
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
            Warning::CalibrationIgnored => write!(
                f,
                "the file holds calibrated DSF/BSDF values; the raw scale/normalise option was \
                 not used"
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
    /// The samples, in RADIANCE coordinates, values in BSDF (1/sr).
    pub set: IncidentSet,
    pub header: Header,
    pub calibration: Calibration,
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
    if let RawHandling::Scale(s) = opts.raw {
        if !(s.is_finite() && s > 0.0) {
            return Err(err(0, ErrorKind::BadScale(s)));
        }
    }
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
    st.finish(header, warnings, opts).map_err(|k| err(line, k))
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

/// What the value column becomes while reading; raw values under normalisation stay raw until
/// the integral is known.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Conversion {
    /// BSDF = value.
    Bsdf,
    /// BSDF = value × scale / |cos θout| (scale 1 for DSF files).
    Dsf { scale: f64 },
    /// Keep the raw value; scaled and divided by |cos θout| in `finish`.
    Deferred,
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
            (ValueFormat::Dsf, _) => Conversion::Dsf { scale: 1.0 },
            (ValueFormat::Raw { .. }, RawHandling::Scale(s)) => Conversion::Dsf { scale: s },
            (ValueFormat::Raw { .. }, RawHandling::Uncalibrated) => Conversion::Dsf { scale: 1.0 },
            (ValueFormat::Raw { .. }, RawHandling::NormaliseToFrontIntegral) => {
                if h.front_integral.is_none() {
                    return Err(ErrorKind::Normalise(
                        "the file has no usable #front_integral; pass an explicit scale"
                            .to_string(),
                    ));
                }
                Conversion::Deferred
            }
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
        let outgoing = a.dir();
        if value < 0.0 {
            self.negative += 1;
        }
        let bsdf = match self.conversion {
            Conversion::Bsdf | Conversion::Deferred => value,
            Conversion::Dsf { scale } => value * scale / outgoing.z().abs(),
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

    fn finish(
        mut self,
        mut header: Header,
        mut warnings: Vec<Warning>,
        opts: &ReadOptions,
    ) -> Result<PabOpto, ErrorKind> {
        let Some((detector, _)) = self.detector else {
            return Err(ErrorKind::NoData);
        };
        let calibration = match (self.conversion, opts.raw) {
            (Conversion::Bsdf, _) => Calibration::AsMeasured,
            (Conversion::Dsf { .. }, RawHandling::Scale(scale))
                if matches!(header.format, Some(ValueFormat::Raw { .. })) =>
            {
                Calibration::Scaled { scale }
            }
            (Conversion::Dsf { .. }, _) => Calibration::AsMeasured,
            (Conversion::Deferred, _) => self.normalise(&header)?,
        };
        let raw_file = matches!(header.format, Some(ValueFormat::Raw { .. }));
        if !raw_file && !matches!(opts.raw, RawHandling::Reject | RawHandling::Uncalibrated) {
            warnings.push(Warning::CalibrationIgnored);
        }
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
            calibration,
            warnings,
        })
    }

    /// Raw values → BSDF with Σ DSF_k w_k = `#front_integral`.
    fn normalise(&mut self, header: &Header) -> Result<Calibration, ErrorKind> {
        let front_integral = header.front_integral.ok_or_else(|| {
            ErrorKind::Normalise("the file has no usable #front_integral".to_string())
        })?;
        let dirs: Vec<Dir> = self.samples.iter().map(|s| s.outgoing).collect();
        // Uncapped weights: `#front_integral` is the instrument's hemispherical value, so gaps
        // in the sampling (holder, head shadow) count with their nearest samples' values
        // rather than as zero, and the weights cover the whole hemisphere (2π).
        let w = solid_angle_weights_with(&dirs, &SolidAngleOptions { cap_factor: None })
            .map_err(|e| ErrorKind::Normalise(e.to_string()))?;
        let raw_integral: f64 = self.samples.iter().zip(&w).map(|(s, w)| s.value * w).sum();
        let solid_angle: f64 = w.iter().sum();
        if !(raw_integral.is_finite() && raw_integral > 0.0) {
            return Err(ErrorKind::Normalise(format!(
                "the integral of the raw values is {raw_integral}, not positive; pass an \
                 explicit scale"
            )));
        }
        let scale = front_integral / raw_integral;
        for s in &mut self.samples {
            s.value = s.value * scale / s.outgoing.z().abs();
            if !s.value.is_finite() {
                return Err(ErrorKind::Normalise(format!(
                    "scale {scale} makes a value non-finite"
                )));
            }
        }
        Ok(Calibration::Normalised {
            front_integral,
            raw_integral,
            scale,
            solid_angle,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;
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
        assert_eq!(p.calibration, Calibration::AsMeasured);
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
        // A scale given for a calibrated file is not applied, and the result says so.
        let scaled = ReadOptions {
            flip: false,
            raw: RawHandling::Scale(3.0),
        };
        let p = read_str(t, "x", &scaled).unwrap();
        assert!((p.set.samples[0].value - 1.0).abs() < 1e-12);
        assert_eq!(p.calibration, Calibration::AsMeasured);
        assert_eq!(p.warnings, vec![Warning::CalibrationIgnored]);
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
        assert!(e.to_string().contains("pass a scale"), "{e}");
        assert!(e.to_string().contains("this file has one"), "{e}");
        let e = err_of(
            &raw_text(None),
            &ReadOptions {
                flip: false,
                raw: RawHandling::NormaliseToFrontIntegral,
            },
        );
        assert!(e.to_string().contains("no usable #front_integral"), "{e}");
        let e = err_of(
            &raw_text(None),
            &ReadOptions {
                flip: false,
                raw: RawHandling::Scale(-1.0),
            },
        );
        assert!(matches!(e.kind, ErrorKind::BadScale(_)));
    }

    #[test]
    fn raw_export_scaled() {
        let p = read_str(
            &raw_text(None),
            "m.txt",
            &ReadOptions {
                flip: false,
                raw: RawHandling::Scale(0.1),
            },
        )
        .unwrap();
        assert_eq!(p.calibration, Calibration::Scaled { scale: 0.1 });
        // DSF = 0.2 cos -> BSDF 0.2.
        assert!(p.set.samples.iter().all(|s| (s.value - 0.2).abs() < 1e-12));
        assert!(p.calibration.note().contains("scaled by 0.1"));
        assert!(p.warnings.contains(&Warning::DatapointsMismatch {
            declared: 99,
            actual: 3240
        }));
        assert_eq!(p.header.sample_name.as_deref(), Some("Mountain export"));
        assert!(p.header.keys.iter().any(|k| k.key == "measured_at"));
    }

    #[test]
    fn raw_export_normalised_on_a_grid() {
        let p = read_str(
            &raw_text(Some(0.8)),
            "m.txt",
            &ReadOptions {
                flip: false,
                raw: RawHandling::NormaliseToFrontIntegral,
            },
        )
        .unwrap();
        let Calibration::Normalised {
            scale, solid_angle, ..
        } = p.calibration
        else {
            panic!("{:?}", p.calibration);
        };
        assert!((solid_angle - 2.0 * PI).abs() < 1e-9);
        // Lambertian with reflectance 0.8: BSDF 0.8/pi everywhere (midpoint-rule accuracy).
        for s in &p.set.samples {
            assert!((s.value * PI / 0.8 - 1.0).abs() < 2e-3, "{}", s.value);
        }
        assert!(scale > 0.0);
        assert!(p.calibration.note().contains("normalised"));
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
