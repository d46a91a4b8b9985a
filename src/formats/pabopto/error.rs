//! Errors of the pab-opto reader: every one names the file and the line it was found on.

use thiserror::Error;

/// A pab-opto file could not be read. `line` is 1-based; it is the line where the problem was
/// detected (for whole-file problems such as a missing incident angle, the last line read).
#[derive(Debug, Error, Clone, PartialEq)]
#[error("{file}:{line}: {kind}")]
pub struct PabOptoError {
    /// The name the caller gave for the input (usually its path).
    pub file: String,
    pub line: u64,
    pub kind: ErrorKind,
}

/// What went wrong.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ErrorKind {
    #[error("read error: {0}")]
    Io(String),
    #[error("no `#format:` line; expected `#format: theta phi DSF` (or BSDF, BRDF, BTDF)")]
    MissingFormat,
    #[error(
        "unknown format `{0}`; expected `#format: theta phi X` with X one of DSF, BSDF, BRDF, \
         BTDF, or a bracketed raw unit such as [uA]"
    )]
    UnknownFormat(String),
    #[error("unknown colorimetry `{0}`; expected CIE-Y or CIE-XYZ")]
    UnknownColorimetry(String),
    #[error("no incident angle: give `#intheta T` and `#inphi P`, or `#incident_angle T P`")]
    MissingIncidentAngle,
    #[error("`#{key}`: {field} `{text}` is not a number")]
    BadHeaderNumber {
        key: String,
        field: &'static str,
        text: String,
    },
    #[error("`#{key}`: missing {field}")]
    MissingHeaderValue { key: String, field: &'static str },
    #[error("incident theta {0} is outside [0, 180] degrees")]
    IncidentThetaRange(f64),
    #[error("data: {field} `{text}` is not a number")]
    BadNumber { field: &'static str, text: String },
    #[error("data: {field} is {value}, not a finite number")]
    NotFinite { field: &'static str, value: f64 },
    #[error("data: expected {expected} numbers (theta phi {values}), found {found}")]
    WrongValueCount {
        expected: usize,
        found: usize,
        values: &'static str,
    },
    #[error("data: outgoing theta {0} is outside [0, 180] degrees")]
    OutgoingThetaRange(f64),
    #[error(
        "data point on the {found} side (theta {theta}) but the first data point (line \
         {first_line}) is on the {expected} side; a file holds one hemisphere only"
    )]
    MixedSides {
        expected: &'static str,
        found: &'static str,
        theta: f64,
        first_line: u64,
    },
    #[error("header line after the data started (line {data_start}); header lines come first")]
    HeaderAfterData { data_start: u64 },
    #[error("no data points")]
    NoData,
    #[error(
        "raw detector signal `{unit}` needs a calibration; choose one of: --beam-signal UA \
         --aperture-sr SR (DSF = raw / (beam x aperture)); --reference FILE \
         --reference-reflectance R (a diffuse standard measured the same way); --scale S (pass \
         a scale: value x S = DSF); --relative (keep relative units). #front_integral{hint} is \
         the integral of the raw values (uA sr), not a reflectance, so it calibrates nothing"
    )]
    RawNeedsCalibration { unit: String, hint: &'static str },
}
