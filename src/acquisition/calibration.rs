//! Calibration: raw detector counts to BSDF.
//!
//! The detector reports counts with a range index (dark offset included). What it saw as a
//! current is `(counts - dark[range]) * gain[range]`. The whole incident beam, seen by the
//! detector, would give `responsivity * lamp` where `lamp` is the lamp monitor's current:
//! dividing by it removes the lamp's brightness, and referring every sample to the scan's
//! *reference* monitor reading (taken once when the scan first starts) makes all runs of a
//! scan, resumed or not, share one calibration. The radiance seen through the aperture of
//! solid angle `omega`, over the incident flux, per projected solid angle, is the BSDF:
//!
//! `bsdf = (counts - dark[r]) * gain[r] / (responsivity * lamp_ref * omega * |cos theta_out|)`
//!
//! The calibration is stored with the scan (`scans.calibration_json`) so the stored BSDF values
//! can always be recomputed from the stored raw counts.

use crate::bsdf::Dir;
use crate::device::DetectorInfo;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Cosines below this are treated as grazing: the BSDF would be dominated by the division.
pub const MIN_COS: f64 = 1e-3;

/// Everything needed to turn one raw sample into BSDF.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Dark counts per range (shutter closed), index = range.
    pub dark: Vec<f64>,
    /// Amperes per count per range.
    pub gains: Vec<f64>,
    /// Lamp monitor reference current, amperes.
    pub lamp_ref_a: f64,
    /// Detector current per monitor current for the whole beam.
    pub responsivity: f64,
    /// Aperture solid angle, sr.
    pub solid_angle_sr: f64,
    /// Counts at full scale.
    pub full_scale: f64,
}

/// A calibration that cannot be used.
#[derive(Debug, Error, PartialEq)]
pub enum CalibrationError {
    #[error("detector reports {gains} gains but {dark} dark readings were taken")]
    RangeMismatch { gains: usize, dark: usize },
    #[error("calibration field {field} is {value}: must be finite and positive")]
    NotPositive { field: &'static str, value: f64 },
    #[error("range {range} has no calibration (detector has {ranges} ranges)")]
    NoRange { range: u8, ranges: usize },
}

impl Calibration {
    /// Assembles and checks a calibration from the detector's facts, dark readings per range
    /// and the lamp reference.
    pub fn new(
        det: &DetectorInfo,
        dark: Vec<f64>,
        lamp_ref_a: f64,
    ) -> Result<Calibration, CalibrationError> {
        if dark.len() != det.gains.len() || dark.is_empty() {
            return Err(CalibrationError::RangeMismatch {
                gains: det.gains.len(),
                dark: dark.len(),
            });
        }
        let positive = |field, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(CalibrationError::NotPositive { field, value })
            }
        };
        positive("lamp_ref_a", lamp_ref_a)?;
        positive("responsivity", det.responsivity)?;
        positive("solid_angle_sr", det.solid_angle_sr)?;
        for &g in &det.gains {
            positive("gains", g)?;
        }
        for &d in &dark {
            if !d.is_finite() {
                return Err(CalibrationError::NotPositive {
                    field: "dark",
                    value: d,
                });
            }
        }
        Ok(Calibration {
            dark,
            gains: det.gains.clone(),
            lamp_ref_a,
            responsivity: det.responsivity,
            solid_angle_sr: det.solid_angle_sr,
            full_scale: det.full_scale,
        })
    }

    /// BSDF (1/sr) of a raw sample at `outgoing` (sample frame).
    pub fn bsdf(&self, counts: f64, range: u8, outgoing: Dir) -> Result<f64, CalibrationError> {
        let r = range as usize;
        let (Some(&dark), Some(&gain)) = (self.dark.get(r), self.gains.get(r)) else {
            return Err(CalibrationError::NoRange {
                range,
                ranges: self.gains.len(),
            });
        };
        let cos = outgoing.z().abs().max(MIN_COS);
        Ok((counts - dark) * gain
            / (self.responsivity * self.lamp_ref_a * self.solid_angle_sr * cos))
    }

    /// Standard deviation of [`Self::bsdf`] for a true value `f`, from the detector's noise
    /// model (`sd² = (rel_noise · s)² + dark_sd²` in counts, `s` the signal `f` gives).
    /// `None` for an unknown range.
    pub fn sigma(&self, det: &DetectorInfo, f: f64, range: u8, outgoing: Dir) -> Option<f64> {
        let g = *self.gains.get(range as usize)?;
        let den = self.responsivity
            * self.lamp_ref_a
            * self.solid_angle_sr
            * outgoing.z().abs().max(MIN_COS);
        let s = f * den / g;
        let sd = (det.rel_noise * s).hypot(det.dark_sd);
        Some(sd * g / den)
    }

    /// The inverse: the counts a BSDF value gives on `range` (for tests and simulations).
    pub fn counts(&self, bsdf: f64, range: u8, outgoing: Dir) -> Option<f64> {
        let r = range as usize;
        let cos = outgoing.z().abs().max(MIN_COS);
        Some(
            bsdf * self.responsivity * self.lamp_ref_a * self.solid_angle_sr * cos
                / self.gains.get(r)?
                + self.dark.get(r)?,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::Angles;

    fn det() -> DetectorInfo {
        DetectorInfo {
            gains: vec![1e-12, 1e-11, 1e-10],
            full_scale: 60000.0,
            solid_angle_sr: 1e-4,
            responsivity: 0.5,
            rel_noise: 0.01,
            dark_sd: 2.0,
            shadow_deg: 2.0,
        }
    }

    #[test]
    fn formula_and_inverse() {
        let c = Calibration::new(&det(), vec![10.0, 11.0, 12.0], 2e-6).unwrap();
        let o = Angles::new(60.0, 10.0).dir();
        // (1010 - 10) * 1e-12 / (0.5 * 2e-6 * 1e-4 * 0.5) = 1e-9 / 5e-11 = 20.
        let b = c.bsdf(1010.0, 0, o).unwrap();
        assert!((b - 20.0).abs() < 1e-9, "{b}");
        for r in 0..3 {
            let n = c.counts(0.37, r, o).unwrap();
            assert!((c.bsdf(n, r, o).unwrap() - 0.37).abs() < 1e-12);
        }
        // Dark signal calibrates to zero; the same BSDF is fewer counts on a less sensitive range.
        assert_eq!(c.bsdf(11.0, 1, o).unwrap(), 0.0);
        assert!(c.counts(1.0, 2, o).unwrap() < c.counts(1.0, 0, o).unwrap());
        assert!(matches!(
            c.bsdf(1.0, 7, o),
            Err(CalibrationError::NoRange { .. })
        ));
    }

    #[test]
    fn bsdf_inverts_the_signal_chain() {
        let info = DetectorInfo {
            gains: vec![1e-15, 1e-14],
            full_scale: 60000.0,
            solid_angle_sr: 1e-4,
            responsivity: 1000.0,
            rel_noise: 0.02,
            dark_sd: 2.0,
            shadow_deg: 3.0,
        };
        let c = Calibration::new(&info, vec![40.0, 43.0], 1e-6).unwrap();
        let o = Angles::new(60.0, 0.0).dir();
        // f = 5e-4: current = 1000 * 1e-6 * 5e-4 * 0.5 * 1e-4 = 2.5e-11 A = 2500 counts in range 1.
        let f = c.bsdf(2500.0 + 43.0, 1, o).unwrap();
        assert!((f - 5e-4).abs() < 1e-15, "{f}");
        assert!(c.bsdf(1.0, 5, o).is_err());
        let s = c.sigma(&info, 5e-4, 1, o).unwrap();
        assert!((s / 5e-4 - (0.02f64 * 2500.0).hypot(2.0) / 2500.0).abs() < 1e-9);
    }

    #[test]
    fn bad_inputs_are_refused() {
        assert!(matches!(
            Calibration::new(&det(), vec![1.0], 1.0),
            Err(CalibrationError::RangeMismatch { .. })
        ));
        assert!(matches!(
            Calibration::new(&det(), vec![1.0; 3], 0.0),
            Err(CalibrationError::NotPositive {
                field: "lamp_ref_a",
                ..
            })
        ));
    }
}
