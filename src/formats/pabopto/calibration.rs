//! Calibration of raw Mountain exports: how a detector signal becomes DSF (REFERENCE §3).
//!
//! A raw export (`#format: theta phi [uA]`) holds the detector current, not a DSF. Its
//! `#front_integral` is the integral of that same raw column over the measured solid angle
//! (µA·sr), so scaling the data to it changes nothing and calibrates nothing. An absolute DSF
//! needs a reference for the incident flux, which the file does not carry. A lab has these
//! choices, one [`Calibration`] each:
//!
//! * [`Calibration::Beam`]: the detector's signal for the whole unobstructed beam (measured with
//!   the sample removed) and the detector aperture's solid angle: DSF = raw / (beam × aperture).
//! * [`Calibration::Reference`]: a raw export of a diffuse reference standard of known
//!   reflectance R, measured at the same incidence and settings: the scale makes the
//!   standard's DSF integral, ∫ DSF dω, equal R.
//! * [`Calibration::Scale`]: a factor the lab determined itself (value × scale = DSF).
//! * [`Calibration::Relative`]: keep the detector's units on purpose; every value shown from
//!   such data is labelled [`RELATIVE_UNITS`].
//!
//! Reading and calibrating are two steps: the reader keeps raw values as raw / |cos θout|
//! ([`RawHandling::Uncalibrated`](super::RawHandling)), and [`calibrate`] multiplies them by the
//! calibration's scale, on the parsed file. The same step enforces the input rules a lab
//! expects: a file whose `#datapoints_in_file` promises more points than it holds (a truncated
//! copy) is refused unless the caller allows it.
//!
//! The integral of a reference is Σ raw_k w_k with uncapped solid-angle weights
//! ([`solid_angle_weights_with`]): each sample stands for its Voronoi cell, so gaps in the
//! sampling (sample holder, head shadow) take their neighbours' values and the weights cover
//! the hemisphere, as a hemispherical reflectance needs.

use super::header::ValueFormat;
use super::read::{PabOpto, Warning};
use crate::bsdf::geom::{Angles, Dir, Hemisphere};
use crate::bsdf::solid_angle::{solid_angle_weights_with, SolidAngleOptions};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The label every value of relatively calibrated data carries.
pub const RELATIVE_UNITS: &str = "relative units";
/// The label of absolutely calibrated BSDF values.
pub const ABSOLUTE_UNITS: &str = "1/sr";

/// Incidence difference (degrees) between a reference standard and a sample above which the
/// reference is reported as not measured "the same way".
const REFERENCE_INCIDENCE_TOLERANCE_DEG: f64 = 1.0;

/// How the values of a data set were (or are to be) calibrated to DSF.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Calibration {
    /// The file already held DSF or BSDF values (or the run engine calibrated the detector).
    AsMeasured,
    /// DSF = raw / (beam_signal × aperture_sr).
    Beam {
        /// The detector's signal for the whole unobstructed beam, in the file's raw unit.
        beam_signal: f64,
        /// The detector aperture's solid angle, sr.
        aperture_sr: f64,
    },
    /// Scaled so that the reference standard's DSF integral equals `reflectance`.
    Reference {
        /// The reference export's name (as given).
        file: String,
        reflectance: f64,
        /// Σ raw_k w_k of the reference, in raw unit × sr.
        raw_integral: f64,
        /// Σ w_k, sr (2π when the weights cover the hemisphere).
        solid_angle: f64,
        /// The reference's incident direction (RADIANCE coordinates).
        incident: Angles,
    },
    /// value × scale = DSF.
    Scale { scale: f64 },
    /// Raw values kept (scale 1): DSF in the detector's unit, labelled relative.
    Relative,
}

/// Why a calibration cannot be made or applied.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CalibrationError {
    #[error("{field} {value} is not a finite positive number")]
    NotPositive { field: &'static str, value: f64 },
    #[error("reference reflectance {0} must be in (0, 1]")]
    Reflectance(f64),
    #[error(
        "{file}: a reference standard must be a raw export (`#format: theta phi [unit]`) of a \
         reflection measurement; this one holds {what}"
    )]
    ReferenceKind { file: String, what: String },
    #[error("{file}: the reference's raw integral is {integral}, not positive")]
    ReferenceIntegral { file: String, integral: f64 },
    #[error("{file}: solid-angle weights: {message}")]
    Weights { file: String, message: String },
    #[error(
        "{file}: the reference is in `{reference}` but this file is in `{unit}`; both must \
         come from the same detector settings"
    )]
    UnitMismatch {
        file: String,
        unit: String,
        reference: String,
    },
    #[error(
        "{file}: truncated: #datapoints_in_file says {declared} but {actual} data points were \
         read ({missing_percent:.1}% missing); pass --allow-truncated to use it anyway"
    )]
    Truncated {
        file: String,
        declared: u64,
        actual: u64,
        missing_percent: f64,
    },
    #[error(
        "{file}: raw detector signal `{unit}` needs a calibration; choose --beam-signal UA \
         --aperture-sr SR, --reference FILE --reference-reflectance R, --scale S or --relative"
    )]
    Missing { file: String, unit: String },
}

/// What the caller accepts beyond the strict rules.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputPolicy {
    /// Use a file that holds fewer points than its `#datapoints_in_file` (with a warning).
    pub allow_truncated: bool,
}

impl Calibration {
    /// A beam calibration, checked.
    pub fn beam(beam_signal: f64, aperture_sr: f64) -> Result<Calibration, CalibrationError> {
        positive("beam signal", beam_signal)?;
        positive("aperture solid angle", aperture_sr)?;
        positive("beam signal x aperture", beam_signal * aperture_sr)?;
        Ok(Calibration::Beam {
            beam_signal,
            aperture_sr,
        })
    }

    /// An explicit scale, checked.
    pub fn scale_by(scale: f64) -> Result<Calibration, CalibrationError> {
        positive("scale", scale)?;
        Ok(Calibration::Scale { scale })
    }

    /// The calibration a reference standard gives: `reference` is its raw export read with
    /// [`RawHandling::Uncalibrated`](super::RawHandling) (values raw / |cos θout|), `file` its
    /// name, `reflectance` its known hemispherical reflectance.
    pub fn reference(
        reference: &PabOpto,
        file: &str,
        reflectance: f64,
    ) -> Result<Calibration, CalibrationError> {
        if !(reflectance.is_finite() && reflectance > 0.0 && reflectance <= 1.0) {
            return Err(CalibrationError::Reflectance(reflectance));
        }
        let raw = matches!(reference.header.format, Some(ValueFormat::Raw { .. }));
        if !raw || reference.set.component.kind != Hemisphere::Reflection {
            let what = if raw {
                "a transmission measurement".to_string()
            } else {
                "calibrated DSF/BSDF values".to_string()
            };
            return Err(CalibrationError::ReferenceKind {
                file: file.to_string(),
                what,
            });
        }
        let dirs: Vec<Dir> = reference.set.samples.iter().map(|s| s.outgoing).collect();
        let w = solid_angle_weights_with(&dirs, &SolidAngleOptions { cap_factor: None }).map_err(
            |e| CalibrationError::Weights {
                file: file.to_string(),
                message: e.to_string(),
            },
        )?;
        let raw_integral: f64 = reference
            .set
            .samples
            .iter()
            .zip(&w)
            .map(|(s, w)| s.value * s.outgoing.z().abs() * w)
            .sum();
        if !(raw_integral.is_finite() && raw_integral > 0.0) {
            return Err(CalibrationError::ReferenceIntegral {
                file: file.to_string(),
                integral: raw_integral,
            });
        }
        Ok(Calibration::Reference {
            file: file.to_string(),
            reflectance,
            raw_integral,
            solid_angle: w.iter().sum(),
            incident: reference.set.incident.angles(),
        })
    }

    /// DSF per raw unit.
    pub fn scale(&self) -> f64 {
        match self {
            Calibration::AsMeasured | Calibration::Relative => 1.0,
            Calibration::Beam {
                beam_signal,
                aperture_sr,
            } => 1.0 / (beam_signal * aperture_sr),
            Calibration::Reference {
                reflectance,
                raw_integral,
                ..
            } => reflectance / raw_integral,
            Calibration::Scale { scale } => *scale,
        }
    }

    /// Whether values calibrated this way are relative (not in 1/sr).
    pub fn is_relative(&self) -> bool {
        matches!(self, Calibration::Relative)
    }

    /// [`RELATIVE_UNITS`] or [`ABSOLUTE_UNITS`].
    pub fn units(&self) -> &'static str {
        if self.is_relative() {
            RELATIVE_UNITS
        } else {
            ABSOLUTE_UNITS
        }
    }

    /// The kind's name, as stored (`beam`, `reference`, `scale`, `relative`, `as-measured`).
    pub fn kind(&self) -> &'static str {
        match self {
            Calibration::AsMeasured => "as-measured",
            Calibration::Beam { .. } => "beam",
            Calibration::Reference { .. } => "reference",
            Calibration::Scale { .. } => "scale",
            Calibration::Relative => "relative",
        }
    }

    /// One line for a person.
    pub fn note(&self) -> String {
        match self {
            Calibration::AsMeasured => "values used as measured (DSF/BSDF)".into(),
            Calibration::Beam {
                beam_signal,
                aperture_sr,
            } => format!(
                "DSF = raw / (beam signal {beam_signal} x aperture {aperture_sr} sr), scale {:e}",
                self.scale()
            ),
            Calibration::Reference {
                file,
                reflectance,
                raw_integral,
                solid_angle,
                ..
            } => format!(
                "scaled to reference standard {file} (reflectance {reflectance}): its raw \
                 integral {raw_integral:e} over {solid_angle:.4} sr, scale {:e}",
                self.scale()
            ),
            Calibration::Scale { scale } => format!("raw values x {scale} (given) = DSF"),
            Calibration::Relative => format!(
                "{RELATIVE_UNITS}: raw detector values kept (no flux reference); \
                 #front_integral is their own integral, not a reflectance"
            ),
        }
    }
}

fn positive(field: &'static str, value: f64) -> Result<(), CalibrationError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(CalibrationError::NotPositive { field, value })
    }
}

/// The result of calibrating one file.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibrated {
    /// What was applied to this file: the requested calibration for a raw file,
    /// [`Calibration::AsMeasured`] for a file that already held DSF/BSDF.
    pub applied: Calibration,
    /// Things the user should hear about (already prefixed with nothing; the caller names the
    /// file).
    pub warnings: Vec<String>,
}

/// Applies `cal` to a file read with [`RawHandling::Uncalibrated`](super::RawHandling) and
/// enforces `policy`. `None` means no calibration was chosen: a raw file is then refused with
/// the list of choices. A file that already holds DSF/BSDF is left as it is (a warning says
/// the option was not used, unless it was `--relative`, which only labels).
pub fn calibrate(
    p: &mut PabOpto,
    file: &str,
    cal: Option<&Calibration>,
    policy: &InputPolicy,
) -> Result<Calibrated, CalibrationError> {
    let mut warnings = Vec::new();
    // Truncation: the reader reports a count mismatch; more promised than read is refused.
    let mut keep = Vec::with_capacity(p.warnings.len());
    for w in p.warnings.drain(..) {
        match w {
            Warning::DatapointsMismatch { declared, actual } if declared > actual => {
                let missing_percent = 100.0 * (declared - actual) as f64 / declared as f64;
                if !policy.allow_truncated {
                    return Err(CalibrationError::Truncated {
                        file: file.to_string(),
                        declared,
                        actual,
                        missing_percent,
                    });
                }
                warnings.push(format!(
                    "truncated: #datapoints_in_file says {declared} but {actual} data points were \
                     read ({missing_percent:.1}% missing); used because of --allow-truncated"
                ));
            }
            other => keep.push(other),
        }
    }
    p.warnings = keep;
    let unit = match &p.header.format {
        Some(ValueFormat::Raw { unit }) => unit.clone(),
        _ => {
            if let Some(c) = cal {
                if !matches!(c, Calibration::Relative | Calibration::AsMeasured) {
                    warnings.push(format!(
                        "the file holds calibrated DSF/BSDF values; the {} calibration was not \
                         used",
                        c.kind()
                    ));
                }
            }
            return Ok(Calibrated {
                applied: Calibration::AsMeasured,
                warnings,
            });
        }
    };
    let cal = match cal {
        None | Some(Calibration::AsMeasured) => {
            return Err(CalibrationError::Missing {
                file: file.to_string(),
                unit,
            })
        }
        Some(c) => c,
    };
    if let Calibration::Reference {
        incident,
        file: rfile,
        ..
    } = cal
    {
        let off = p.set.incident.angle_to(incident.dir()).to_degrees();
        if off > REFERENCE_INCIDENCE_TOLERANCE_DEG {
            warnings.push(format!(
                "the reference {rfile} was measured at incidence {incident}, this file at {} \
                 ({off:.1} degrees apart); the scale assumes the same settings",
                p.set.incident.angles()
            ));
        }
    }
    let scale = cal.scale();
    if scale != 1.0 {
        for s in &mut p.set.samples {
            s.value *= scale;
        }
    }
    Ok(Calibrated {
        applied: cal.clone(),
        warnings,
    })
}

/// The raw unit of a file (`uA` for `#format: theta phi [uA]`), if it is raw.
pub fn raw_unit(p: &PabOpto) -> Option<&str> {
    match &p.header.format {
        Some(ValueFormat::Raw { unit }) => Some(unit),
        _ => None,
    }
}

/// Checks that a file and the reference standard share a raw unit.
pub fn check_reference_unit(
    p: &PabOpto,
    file: &str,
    reference_unit: &str,
) -> Result<(), CalibrationError> {
    match raw_unit(p) {
        Some(u) if u != reference_unit => Err(CalibrationError::UnitMismatch {
            file: file.to_string(),
            unit: u.to_string(),
            reference: reference_unit.to_string(),
        }),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::formats::pabopto::{read_str, RawHandling, ReadOptions};
    use std::f64::consts::PI;

    const UNCAL: ReadOptions = ReadOptions {
        flip: false,
        raw: RawHandling::Uncalibrated,
    };

    /// A uniform theta-phi grid of a Lambertian reflector: raw = k * rho/pi * cos.
    fn lambertian(k: f64, rho: f64, declared: Option<usize>) -> String {
        let mut t = String::from("#format: theta phi [uA]\n#intheta 0\n#inphi 0\n#upphi 90\n");
        if let Some(n) = declared {
            t.push_str(&format!("#datapoints_in_file\t{n}\n"));
        }
        for it in 0..45 {
            let th = 1.0 + 2.0 * it as f64;
            for ip in 0..72 {
                let ph = 5.0 * ip as f64;
                t.push_str(&format!(
                    "{th} {ph} {}\n",
                    k * rho / PI * th.to_radians().cos()
                ));
            }
        }
        t
    }

    #[test]
    fn every_route_gives_the_scale_it_promises() {
        let mut p = read_str(&lambertian(200.0, 0.5, None), "s", &UNCAL).unwrap();
        let c = Calibration::beam(400.0, 0.0025).unwrap();
        assert_eq!(c.scale(), 1.0 / 1.0);
        let r = calibrate(&mut p, "s", Some(&c), &InputPolicy::default()).unwrap();
        assert_eq!(r.applied, c);
        // DSF = raw / (beam x aperture) = raw / 1 -> BSDF = 200 * 0.5 / pi.
        assert!((p.set.samples[0].value - 100.0 / PI).abs() < 1e-9);

        let std = read_str(&lambertian(200.0, 0.99, None), "ref", &UNCAL).unwrap();
        let c = Calibration::reference(&std, "ref", 0.99).unwrap();
        // The midpoint grid integrates cos to within 2e-3.
        assert!((c.scale() * 200.0 - 1.0).abs() < 2e-3, "{}", c.scale());
        assert!(c.note().contains("reference standard ref"));
        assert!(Calibration::scale_by(-1.0).is_err());
        assert!(Calibration::beam(0.0, 1.0).is_err());
        assert!(matches!(
            Calibration::reference(&std, "ref", 1.5),
            Err(CalibrationError::Reflectance(_))
        ));
        assert_eq!(Calibration::Relative.units(), RELATIVE_UNITS);
        assert_eq!(c.units(), ABSOLUTE_UNITS);
    }

    #[test]
    fn raw_without_a_choice_and_truncated_copies_are_refused() {
        let text = lambertian(1.0, 0.5, Some(4000));
        let mut p = read_str(&text, "s", &UNCAL).unwrap();
        let e = calibrate(
            &mut p.clone(),
            "s",
            None,
            &InputPolicy {
                allow_truncated: true,
            },
        )
        .unwrap_err();
        for choice in ["--beam-signal", "--reference", "--scale", "--relative"] {
            assert!(e.to_string().contains(choice), "{e}");
        }
        let e = calibrate(
            &mut p.clone(),
            "s",
            Some(&Calibration::Relative),
            &InputPolicy::default(),
        )
        .unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("4000") && msg.contains("3240") && msg.contains("19.0% missing"));
        let r = calibrate(
            &mut p,
            "s",
            Some(&Calibration::Relative),
            &InputPolicy {
                allow_truncated: true,
            },
        )
        .unwrap();
        assert!(r.warnings[0].contains("4000") && r.warnings[0].contains("3240"));
        // More points than declared is only the reader's warning.
        let mut p = read_str(&lambertian(1.0, 0.5, Some(10)), "s", &UNCAL).unwrap();
        let r = calibrate(
            &mut p,
            "s",
            Some(&Calibration::Relative),
            &InputPolicy::default(),
        )
        .unwrap();
        assert!(r.warnings.is_empty());
        assert_eq!(p.warnings.len(), 1);
    }

    #[test]
    fn calibrated_files_are_left_alone() {
        let t = "#format: theta phi DSF\n#intheta 0\n#inphi 0\n60 0 0.5\n";
        let mut p = read_str(t, "x", &UNCAL).unwrap();
        let r = calibrate(
            &mut p,
            "x",
            Some(&Calibration::Scale { scale: 3.0 }),
            &InputPolicy::default(),
        )
        .unwrap();
        assert_eq!(r.applied, Calibration::AsMeasured);
        assert!(r.warnings[0].contains("not used"));
        assert!((p.set.samples[0].value - 1.0).abs() < 1e-12);
        let r = calibrate(&mut p, "x", None, &InputPolicy::default()).unwrap();
        assert!(r.warnings.is_empty());
    }
}
