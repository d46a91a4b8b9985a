//! pab-opto measurement files: pgII "Mountain" exports and RADIANCE `pabopto2bsdf` input
//! (REFERENCE §3). One file holds the samples of one incident direction on one hemisphere.
//!
//! # Reading
//!
//! [`read`] streams a file line by line from any [`BufRead`](std::io::BufRead) (the file is never
//! held as a whole) and returns a [`PabOpto`]: an [`IncidentSet`](crate::bsdf::measured::IncidentSet)
//! with values in BSDF (1/sr), the parsed [`Header`] and any [`Warning`]s.
//!
//! ```
//! use goniod::formats::pabopto::{read_str, ReadOptions};
//! let text = "#sample_name \"white\"\n#format: theta phi BSDF\n#upphi 90\n#intheta 0\n#inphi 0\n\
//!             30 0 0.3183\n45 90 0.3183\n";
//! let p = read_str(text, "white.txt", &ReadOptions::default()).unwrap();
//! assert_eq!(p.set.samples.len(), 2);
//! assert_eq!(p.header.sample_name.as_deref(), Some("white"));
//! ```
//!
//! The header and angle semantics are `pabopto2bsdf`'s:
//!
//! * Header lines have `#` in column 1; the first other line starts the data. A key follows the
//!   `#` directly and is separated from its value by spaces or tabs. Unknown keys are kept in
//!   [`Header::keys`] and otherwise ignored.
//! * `#sample_name "text"`, `#format: theta phi DSF|BSDF|BRDF|BTDF` (DSF = BSDF·|cos θout|),
//!   `#intheta T` + `#inphi P` or `#incident_angle T P`, `#upphi U` (default 0),
//!   `#colorimetry: CIE-Y` (one value per point, the default) or `CIE-XYZ` (three; Y is used).
//! * Angles: with [`ReadOptions::flip`] (RADIANCE's `-t`), (θ, φ) → (180 − θ, 360 − φ); then
//!   φ += 90 − upphi, for the incident and every outgoing direction alike. A file with `#upphi 90`
//!   is therefore in plain RADIANCE coordinates.
//! * The component: the source side is front when the (transformed) incident θ ≤ 90; the
//!   detector side is front when the first data point's θ ≤ 90. Any later point on the other
//!   side is an error naming the line, as `pabopto2bsdf` refuses such files.
//!
//! Where goniod is stricter or friendlier than `pabopto2bsdf`, on purpose:
//!
//! * Each data line must hold exactly 2 + (1 or 3) numbers; RADIANCE reads a free token stream
//!   and silently misreads an extra column. Blank lines are allowed; a `#` line after the data
//!   began is an error (RADIANCE silently stops reading there).
//! * A number that does not parse, NaN or infinity is an error naming the line and field
//!   (RADIANCE's `sscanf` ignores such header lines and would then report a missing angle).
//! * A key glued to its value (`#upphi90`) is an unknown key here.
//! * `#sample_name` without quotes is accepted (trimmed).
//! * An outgoing θ of exactly 90 (the horizon; RADIANCE aborts on it, and a DSF there has no
//!   BSDF) is dropped and counted in [`Warning::DroppedHorizon`].
//! * Raw Mountain exports (`#format: theta phi [uA]`, any bracketed unit) are rejected unless
//!   [`ReadOptions::raw`] says what to do with them. The commands read them
//!   [`RawHandling::Uncalibrated`] and calibrate the parsed file in a second step
//!   ([`calibration`]: beam signal and aperture, a reference standard, a scale, or relative
//!   units on purpose, [`calibration::Calibration`]). `#front_integral` is the integral of
//!   the raw column itself (µA·sr), not a reflectance: scaling to it calibrates nothing.
//! * A `#datapoints_in_file N` that disagrees with the real count is a [`Warning`].
//!
//! # Writing
//!
//! [`write`] emits a file `pabopto2bsdf` accepts, in plain RADIANCE coordinates (`#upphi 90`),
//! with shortest round-trip number formatting so that reading it back gives the same numbers.
//! See [`write`] for the horizon rule.

pub mod calibration;
mod error;
mod header;
mod read;
mod write;

pub use error::{ErrorKind, PabOptoError};
pub use header::{Colorimetry, Header, HeaderKey, ValueFormat};
pub use read::{read, read_str, PabOpto, RawHandling, ReadOptions, Warning};
pub use write::{
    write, write_header, write_record, WriteFormat, WriteHeader, WriteReport, HORIZON_NUDGE,
};
