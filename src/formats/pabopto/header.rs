//! The header of a pab-opto file: the keys `pabopto2bsdf` knows, the Mountain extras goniod
//! uses, and every raw key line kept in order for provenance.

use super::error::ErrorKind;
use crate::bsdf::geom::Angles;
use serde::{Deserialize, Serialize};

/// What the value column holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum ValueFormat {
    /// BSDF · |cos θout|.
    Dsf,
    /// BSDF in 1/sr (`BSDF`, `BRDF` and `BTDF` are synonyms).
    Bsdf,
    /// A raw detector signal in the given unit (Mountain exports: `[uA]`), not calibrated.
    Raw { unit: String },
}

impl ValueFormat {
    /// Parses the third word of `#format: theta phi X`.
    fn parse(word: &str) -> Option<ValueFormat> {
        if word.eq_ignore_ascii_case("DSF") {
            Some(ValueFormat::Dsf)
        } else if ["BSDF", "BRDF", "BTDF"]
            .iter()
            .any(|w| word.eq_ignore_ascii_case(w))
        {
            Some(ValueFormat::Bsdf)
        } else if word.len() > 2 && word.starts_with('[') && word.ends_with(']') {
            Some(ValueFormat::Raw {
                unit: word[1..word.len() - 1].to_string(),
            })
        } else {
            None
        }
    }
}

/// How many values each data point has.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Colorimetry {
    /// One photometric value per point.
    #[default]
    CieY,
    /// X, Y, Z per point; goniod keeps Y.
    CieXyz,
}

impl Colorimetry {
    /// Values per data point.
    pub fn values(self) -> usize {
        match self {
            Colorimetry::CieY => 1,
            Colorimetry::CieXyz => 3,
        }
    }
}

/// One `#key value` line as written (key without `#`, value trimmed).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeaderKey {
    pub line: u64,
    pub key: String,
    pub value: String,
}

/// The parsed header. Angles are as written in the file, before flip and upphi.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub sample_name: Option<String>,
    /// `None` until a `#format:` line is seen (a complete header always has one).
    pub format: Option<ValueFormat>,
    pub colorimetry: Colorimetry,
    /// `#upphi`, degrees; 0 when absent (RADIANCE's default).
    pub upphi: f64,
    /// `#intheta` / `#incident_angle` theta, degrees, as written.
    pub intheta: Option<f64>,
    /// `#inphi` / `#incident_angle` phi, degrees, as written.
    pub inphi: Option<f64>,
    /// Mountain's `#front_integral`, if present and a number.
    pub front_integral: Option<f64>,
    /// Mountain's `#datapoints_in_file`, if present and a number (may be wrong).
    pub datapoints_in_file: Option<u64>,
    /// Data points actually read (excluding dropped horizon points).
    pub data_points: usize,
    /// Data points with a negative value (detector noise), kept as measured.
    pub negative_values: usize,
    /// Every key line in file order, known or not.
    pub keys: Vec<HeaderKey>,
}

impl Default for Header {
    fn default() -> Self {
        Header {
            sample_name: None,
            format: None,
            colorimetry: Colorimetry::CieY,
            upphi: 0.0,
            intheta: None,
            inphi: None,
            front_integral: None,
            datapoints_in_file: None,
            data_points: 0,
            negative_values: 0,
            keys: Vec::new(),
        }
    }
}

/// A header line that goniod noticed but did not fail on.
pub(crate) enum Soft {
    None,
    /// A Mountain key whose value is not a number; it is treated as absent.
    Unparsable {
        key: &'static str,
        text: String,
    },
}

impl Header {
    /// The incident angles as written, if both are known.
    pub fn incident_as_written(&self) -> Option<Angles> {
        Some(Angles::new(self.intheta?, self.inphi?))
    }

    /// Applies one header line (`rest` is the text after `#`, without the line end).
    pub(crate) fn apply(&mut self, rest: &str, line: u64) -> Result<Soft, ErrorKind> {
        let (key, value) = split_key(rest);
        if !key.is_empty() {
            self.keys.push(HeaderKey {
                line,
                key: key.to_string(),
                value: value.to_string(),
            });
        }
        match key {
            "sample_name" => {
                self.sample_name = parse_name(value);
            }
            "format:" => {
                let words: Vec<&str> = value.split_ascii_whitespace().collect();
                match words.as_slice() {
                    ["theta", "phi", kind, ..] => match ValueFormat::parse(kind) {
                        Some(f) => self.format = Some(f),
                        None => return Err(ErrorKind::UnknownFormat(value.to_string())),
                    },
                    _ => return Err(ErrorKind::UnknownFormat(value.to_string())),
                }
            }
            "colorimetry:" => {
                let word = value.split_ascii_whitespace().next().unwrap_or("");
                self.colorimetry = if word.eq_ignore_ascii_case("CIE-Y") {
                    Colorimetry::CieY
                } else if word.eq_ignore_ascii_case("CIE-XYZ") {
                    Colorimetry::CieXyz
                } else {
                    return Err(ErrorKind::UnknownColorimetry(value.to_string()));
                };
            }
            "upphi" => self.upphi = header_number(key, "upphi", value, 0)?,
            "intheta" => self.intheta = Some(header_number(key, "theta", value, 0)?),
            "inphi" => self.inphi = Some(header_number(key, "phi", value, 0)?),
            "incident_angle" => {
                self.intheta = Some(header_number(key, "theta", value, 0)?);
                self.inphi = Some(header_number(key, "phi", value, 1)?);
            }
            "front_integral" => match unquoted(first_word(value)).parse::<f64>() {
                Ok(v) if v.is_finite() => self.front_integral = Some(v),
                _ => {
                    self.front_integral = None;
                    return Ok(Soft::Unparsable {
                        key: "front_integral",
                        text: value.to_string(),
                    });
                }
            },
            "datapoints_in_file" => match unquoted(first_word(value)).parse::<u64>() {
                Ok(v) => self.datapoints_in_file = Some(v),
                Err(_) => {
                    self.datapoints_in_file = None;
                    return Ok(Soft::Unparsable {
                        key: "datapoints_in_file",
                        text: value.to_string(),
                    });
                }
            },
            _ => {}
        }
        Ok(Soft::None)
    }
}

/// Splits `key value`: the key ends at the first space or tab, or just after a `:` (so
/// `format:theta phi DSF` works as it does with RADIANCE's `sscanf`).
fn split_key(rest: &str) -> (&str, &str) {
    let end = rest
        .find([' ', '\t', ':'])
        .map(|k| if rest[k..].starts_with(':') { k + 1 } else { k })
        .unwrap_or(rest.len());
    (&rest[..end], rest[end..].trim())
}

fn first_word(value: &str) -> &str {
    value.split_ascii_whitespace().next().unwrap_or("")
}

/// Mountain quotes some values (`"0.53"`); its own keys are read through the quotes.
fn unquoted(word: &str) -> &str {
    word.trim_matches('"')
}

/// `"text"` → `text` (up to the closing quote, as RADIANCE's `%[^"]`); an unquoted name is
/// taken whole. Empty names are absent.
fn parse_name(value: &str) -> Option<String> {
    let name = match value.strip_prefix('"') {
        Some(inner) => inner.split('"').next().unwrap_or(""),
        None => value,
    };
    let name = name.trim();
    (!name.is_empty()).then(|| name.to_string())
}

/// The `index`-th number of a header value, finite.
fn header_number(
    key: &str,
    field: &'static str,
    value: &str,
    index: usize,
) -> Result<f64, ErrorKind> {
    let Some(word) = value.split_ascii_whitespace().nth(index) else {
        return Err(ErrorKind::MissingHeaderValue {
            key: key.to_string(),
            field,
        });
    };
    match word.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(ErrorKind::BadHeaderNumber {
            key: key.to_string(),
            field,
            text: word.to_string(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn apply(lines: &[&str]) -> Result<Header, ErrorKind> {
        let mut h = Header::default();
        for (k, l) in lines.iter().enumerate() {
            h.apply(l, k as u64 + 1)?;
        }
        Ok(h)
    }

    #[test]
    fn keys_split_on_spaces_tabs_and_colons() {
        assert_eq!(split_key("upphi 90"), ("upphi", "90"));
        assert_eq!(split_key("upphi\t\t90 "), ("upphi", "90"));
        assert_eq!(
            split_key("format: theta phi DSF"),
            ("format:", "theta phi DSF")
        );
        assert_eq!(
            split_key("format:theta phi DSF"),
            ("format:", "theta phi DSF")
        );
        assert_eq!(split_key("lonely"), ("lonely", ""));
        assert_eq!(split_key(""), ("", ""));
    }

    #[test]
    fn every_known_key() {
        let h = apply(&[
            "sample_name \"Orange glass, 4 mm\"",
            "format: theta phi DSF",
            "colorimetry: CIE-XYZ",
            "upphi 45.5",
            "intheta 30",
            "inphi 12.5",
            "front_integral\t0.42",
            "datapoints_in_file\t1234",
            "lamp\t\"HMI 575\"",
        ])
        .unwrap();
        assert_eq!(h.sample_name.as_deref(), Some("Orange glass, 4 mm"));
        assert_eq!(h.format, Some(ValueFormat::Dsf));
        assert_eq!(h.colorimetry, Colorimetry::CieXyz);
        assert_eq!(h.upphi, 45.5);
        assert_eq!(h.incident_as_written(), Some(Angles::new(30.0, 12.5)));
        assert_eq!(h.front_integral, Some(0.42));
        assert_eq!(h.datapoints_in_file, Some(1234));
        assert_eq!(h.keys.len(), 9);
        assert_eq!(h.keys[8].key, "lamp");
        assert_eq!(h.keys[8].value, "\"HMI 575\"");
    }

    #[test]
    fn format_words() {
        for (w, f) in [
            ("DSF", ValueFormat::Dsf),
            ("dsf", ValueFormat::Dsf),
            ("BSDF", ValueFormat::Bsdf),
            ("BRDF", ValueFormat::Bsdf),
            ("btdf", ValueFormat::Bsdf),
            ("[uA]", ValueFormat::Raw { unit: "uA".into() }),
        ] {
            let h = apply(&[&format!("format: theta phi {w}")]).unwrap();
            assert_eq!(h.format, Some(f));
        }
        let h = apply(&["format:\ttheta\tphi\t[uA]"]).unwrap();
        assert_eq!(h.format, Some(ValueFormat::Raw { unit: "uA".into() }));
        assert!(matches!(
            apply(&["format: theta phi XYZ"]),
            Err(ErrorKind::UnknownFormat(_))
        ));
        assert!(matches!(
            apply(&["format: phi theta DSF"]),
            Err(ErrorKind::UnknownFormat(_))
        ));
        assert!(matches!(
            apply(&["format: theta phi []"]),
            Err(ErrorKind::UnknownFormat(_))
        ));
    }

    #[test]
    fn incident_angle_pair_and_later_keys_win() {
        let h = apply(&["incident_angle 45 90", "inphi 10"]).unwrap();
        assert_eq!(h.incident_as_written(), Some(Angles::new(45.0, 10.0)));
        assert!(matches!(
            apply(&["incident_angle 45"]),
            Err(ErrorKind::MissingHeaderValue { field: "phi", .. })
        ));
    }

    #[test]
    fn bad_numbers_name_the_key() {
        for l in ["intheta abc", "inphi nan", "upphi inf", "intheta"] {
            let e = apply(&[l]).unwrap_err();
            let msg = e.to_string();
            assert!(msg.contains(l.split(' ').next().unwrap()), "{msg}");
        }
    }

    #[test]
    fn names_and_soft_keys() {
        assert_eq!(
            apply(&["sample_name plain words "])
                .unwrap()
                .sample_name
                .as_deref(),
            Some("plain words")
        );
        assert_eq!(apply(&["sample_name \"\""]).unwrap().sample_name, None);
        assert_eq!(
            apply(&["sample_name \"open"])
                .unwrap()
                .sample_name
                .as_deref(),
            Some("open")
        );
        let h = apply(&["front_integral \"0.53\"", "datapoints_in_file\t\"12\""]).unwrap();
        assert_eq!(
            (h.front_integral, h.datapoints_in_file),
            (Some(0.53), Some(12))
        );
        let mut h = Header::default();
        assert!(matches!(
            h.apply("front_integral n/a", 1),
            Ok(Soft::Unparsable {
                key: "front_integral",
                ..
            })
        ));
        assert!(matches!(
            h.apply("datapoints_in_file -3", 2),
            Ok(Soft::Unparsable {
                key: "datapoints_in_file",
                ..
            })
        ));
        // Glued key and value: a different key, ignored.
        let h = apply(&["upphi90"]).unwrap();
        assert_eq!(h.upphi, 0.0);
        assert!(matches!(
            apply(&["colorimetry: RGB"]),
            Err(ErrorKind::UnknownColorimetry(_))
        ));
    }
}
