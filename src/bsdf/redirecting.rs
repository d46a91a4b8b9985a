//! An analytic redirecting lobe: the anisotropic part of the simulator's daylight-redirecting
//! film, kept in the core so the simulator and goniod's truth metrics evaluate the same BSDF.

use super::geom::Dir;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// A Gaussian lobe around the reversed incident vector rotated by `tilt_deg` about +X.
///
/// With tilt 0 it is a straight-through (transmission) peak; a tilt moves the peak up or down
/// out of the plane of incidence for every incident azimuth, which no isotropic model
/// (Walter's included) can represent: a daylight-redirecting film.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RedirectingLobe {
    /// Fraction of the incident flux the lobe carries (for a narrow lobe away from grazing).
    pub peak_weight: f64,
    /// Gaussian standard deviation of the lobe, degrees.
    pub width_deg: f64,
    /// Rotation of the lobe centre about +X, degrees.
    pub tilt_deg: f64,
}

impl RedirectingLobe {
    /// Checks that the lobe is usable: a positive width and finite fields.
    pub fn validate(&self) -> Result<(), String> {
        let ok = self.width_deg > 0.0
            && self.width_deg.is_finite()
            && self.peak_weight.is_finite()
            && self.tilt_deg.is_finite();
        if ok {
            Ok(())
        } else {
            Err("lobe: width_deg must be > 0 and all fields finite".into())
        }
    }

    /// The lobe's centre direction for `incident`.
    pub fn centre(&self, incident: Dir) -> Dir {
        let r = glam::DMat3::from_rotation_x(self.tilt_deg.to_radians());
        Dir::new(r * incident.reversed().vec()).unwrap_or(incident.reversed())
    }

    /// The lobe's BSDF value (1/sr).
    pub fn eval(&self, incident: Dir, outgoing: Dir) -> f64 {
        let c = self.centre(incident);
        let s = self.width_deg.to_radians();
        if s <= 0.0 {
            return 0.0;
        }
        let a = outgoing.angle_to(c);
        if a > 8.0 * s {
            return 0.0;
        }
        // ∫ f |cos θo| dω ≈ peak · |c.z| · 2πσ² for a narrow lobe: normalise to the weight.
        let cz = c.z().abs().max(0.05);
        let peak = self.peak_weight / (2.0 * PI * s * s * cz);
        peak * (-0.5 * (a / s).powi(2)).exp()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::geom::Angles;

    #[test]
    fn lobe_peaks_at_the_tilted_reversed_incident_vector() {
        let l = RedirectingLobe {
            peak_weight: 0.5,
            width_deg: 3.0,
            tilt_deg: 20.0,
        };
        let i = Angles::new(40.0, 90.0).dir();
        let c = l.centre(i);
        let at = l.eval(i, c);
        let off = l.eval(i, Angles::new(c.angles().theta + 3.0, c.angles().phi).dir());
        assert!(at > 0.0 && off < at * 0.7);
        // Anisotropic: rotating the incident azimuth does not rotate the lobe with it.
        let i2 = Angles::new(40.0, 0.0).dir();
        let c2 = l.centre(i2).rotated_z(90f64.to_radians());
        assert!(c2.angle_to(c) > 0.1);
    }

    #[test]
    fn bad_lobes_are_refused() {
        let mut l = RedirectingLobe {
            peak_weight: 0.5,
            width_deg: 0.0,
            tilt_deg: 0.0,
        };
        assert!(l.validate().is_err());
        l.width_deg = 2.0;
        l.tilt_deg = f64::NAN;
        assert!(l.validate().is_err());
        l.tilt_deg = 5.0;
        assert!(l.validate().is_ok());
    }
}
