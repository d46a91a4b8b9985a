//! The simulated pgII's optics and detector: a pure function from (material, geometry, key) to
//! a raw reading.
//!
//! * Instrument response: the detector aperture and the beam divergence blur the true BSDF; the
//!   blur is the mean over a small fixed set of direction offsets ([`Instrument::blurred`]), so
//!   tests can compute exactly what the instrument sees.
//! * Signal chain: detector current `I = R · I_lamp · f_blur · |cos θo| · Ω`, counts
//!   `= I / gain[range] + dark[range]`, noise `σ² = (rel · s)² + dark_sd²` (s the signal counts).
//! * Autorange: the smallest range whose full scale holds the noiseless signal (a pure function
//!   of the signal, never of history); above the top range the sample saturates.
//! * Blind: within `shadow_deg` of the lamp the head shadows the beam; only dark signal remains.

use crate::material::Material;
use glam::DVec3;
use goniod::bsdf::geom::Dir;
use goniod::bsdf::Bsdf;
use goniod::device::geometry::{DetectorPos, SamplePose};
use goniod::device::goniometer::{DetectorInfo, SampleStatus};
use goniod::rng;
use serde::{Deserialize, Serialize};

/// Optical and electrical constants of the simulated instrument.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InstrumentConfig {
    /// Angular radius of the detector aperture, degrees.
    pub aperture_deg: f64,
    /// Half-angle of the beam divergence, degrees.
    pub divergence_deg: f64,
    /// Relative noise of one DAQ sample.
    pub rel_noise: f64,
    /// Dark noise of one DAQ sample, counts.
    pub dark_sd: f64,
    /// Number of ranges (decade steps).
    pub ranges: u8,
    /// Amperes per count in range 0.
    pub gain0: f64,
    /// Counts at full scale.
    pub full_scale: f64,
    /// Lamp monitor current at t = 0, amperes.
    pub lamp_a: f64,
    /// Detector current per monitor current for the whole beam.
    pub responsivity: f64,
    /// Angular radius of the head's shadow around the lamp, degrees.
    pub shadow_deg: f64,
    /// DAQ rate during sweeps, Hz.
    pub daq_rate_hz: f64,
}

impl Default for InstrumentConfig {
    fn default() -> Self {
        InstrumentConfig {
            aperture_deg: 0.3,
            divergence_deg: 0.2,
            rel_noise: 0.02,
            dark_sd: 2.0,
            ranges: 8,
            gain0: 1e-15,
            full_scale: 60000.0,
            lamp_a: 1e-6,
            responsivity: 1000.0,
            shadow_deg: 3.0,
            daq_rate_hz: 1000.0,
        }
    }
}

/// One raw detector reading before it is put on the wire.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RawReading {
    pub counts: f64,
    pub range: u8,
    pub status: SampleStatus,
}

/// The instrument: configuration plus the derived offset sets of the blur.
#[derive(Clone, Debug)]
pub struct Instrument {
    pub cfg: InstrumentConfig,
    /// Offsets of the outgoing direction (aperture), radians, as (u, v) in the tangent plane.
    out_offsets: Vec<(f64, f64)>,
    /// Offsets of the incident direction (divergence), radians.
    in_offsets: Vec<(f64, f64)>,
}

/// Centre plus a hexagon at 0.6 of the radius: a 7-point rule for the mean over a small disk.
fn disk_rule(radius_rad: f64) -> Vec<(f64, f64)> {
    let mut v = vec![(0.0, 0.0)];
    if radius_rad > 0.0 {
        for k in 0..6 {
            let a = k as f64 * std::f64::consts::PI / 3.0;
            v.push((0.6 * radius_rad * a.cos(), 0.6 * radius_rad * a.sin()));
        }
    }
    v
}

/// `d` tilted by small angles (u, v) about two axes perpendicular to it.
fn offset(d: Dir, (u, v): (f64, f64)) -> Dir {
    if u == 0.0 && v == 0.0 {
        return d;
    }
    let n = d.vec();
    let helper = if n.z.abs() < 0.9 { DVec3::Z } else { DVec3::X };
    let e1 = n.cross(helper).normalize();
    let e2 = n.cross(e1);
    Dir::new(n + e1 * u.tan() + e2 * v.tan()).unwrap_or(d)
}

impl Instrument {
    pub fn new(cfg: InstrumentConfig) -> Instrument {
        let out_offsets = disk_rule(cfg.aperture_deg.to_radians());
        let in_offsets = disk_rule(cfg.divergence_deg.to_radians());
        Instrument {
            cfg,
            out_offsets,
            in_offsets,
        }
    }

    /// Solid angle of the aperture, sr.
    pub fn solid_angle(&self) -> f64 {
        let r = self.cfg.aperture_deg.to_radians();
        std::f64::consts::TAU * (1.0 - r.cos())
    }

    /// Amperes per count of `range`.
    pub fn gain(&self, range: u8) -> f64 {
        self.cfg.gain0 * 10f64.powi(range as i32)
    }

    /// Dark offset of `range`, counts (what a closed-shutter reading averages to).
    pub fn dark(&self, range: u8) -> f64 {
        40.0 + 3.0 * range as f64
    }

    /// What the daemon needs to calibrate (`DET?`).
    pub fn detector_info(&self) -> DetectorInfo {
        DetectorInfo {
            gains: (0..self.cfg.ranges).map(|r| self.gain(r)).collect(),
            full_scale: self.cfg.full_scale,
            solid_angle_sr: self.solid_angle(),
            responsivity: self.cfg.responsivity,
            rel_noise: self.cfg.rel_noise,
            dark_sd: self.cfg.dark_sd,
            shadow_deg: self.cfg.shadow_deg,
        }
    }

    /// The BSDF as the instrument sees it: the mean of the true BSDF over the aperture and the
    /// beam divergence. Tests compare calibrated readings with this.
    pub fn blurred(&self, m: &Material, incident: Dir, outgoing: Dir) -> f64 {
        let mut sum = 0.0;
        for &a in &self.in_offsets {
            let i = offset(incident, a);
            for &b in &self.out_offsets {
                sum += m.eval(i, offset(outgoing, b));
            }
        }
        sum / (self.in_offsets.len() * self.out_offsets.len()) as f64
    }

    /// Noiseless detector current, amperes, for a lamp monitor current `lamp_a`.
    pub fn detector_current(
        &self,
        m: &Material,
        pose: SamplePose,
        det: DetectorPos,
        lamp_a: f64,
    ) -> f64 {
        let i = pose.incident();
        let o = pose.to_sample(det.lab_dir());
        let f = self.blurred(m, i, o).max(0.0);
        self.cfg.responsivity * lamp_a * f * o.z().abs() * self.solid_angle()
    }

    /// One reading: a pure function of the geometry and `key` (seed, plan, segment, index...).
    /// `noise_scale` shrinks the noise for longer integrations (1 for one DAQ period).
    #[allow(clippy::too_many_arguments)]
    pub fn reading(
        &self,
        m: &Material,
        pose: SamplePose,
        det: DetectorPos,
        lamp_a: f64,
        shutter_open: bool,
        fixed_range: Option<u8>,
        noise_scale: f64,
        key: &[u64],
    ) -> RawReading {
        let blind = det.angle_to_lamp() < self.cfg.shadow_deg;
        let current = if shutter_open && !blind {
            self.detector_current(m, pose, det, lamp_a)
        } else {
            0.0
        };
        let top = self.cfg.ranges.saturating_sub(1);
        let range = match fixed_range {
            Some(r) => r.min(top),
            None => (0..=top)
                .find(|&r| current / self.gain(r) <= 0.9 * self.cfg.full_scale)
                .unwrap_or(top),
        };
        let s = current / self.gain(range);
        let mut k = key.to_vec();
        k.push(11);
        let n1 = rng::normal(&k);
        if let Some(last) = k.last_mut() {
            *last = 12;
        }
        let n2 = rng::normal(&k);
        let counts = self.dark(range)
            + s * (1.0 + self.cfg.rel_noise * noise_scale * n1)
            + self.cfg.dark_sd * noise_scale * n2;
        let (counts, status) = if counts >= self.cfg.full_scale {
            (self.cfg.full_scale, SampleStatus::Saturated)
        } else if blind {
            (counts.max(0.0), SampleStatus::Blind)
        } else {
            (counts.max(0.0), SampleStatus::Ok)
        };
        RawReading {
            counts,
            range,
            status,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::preset;

    #[test]
    fn autorange_spans_decades_and_saturates_above() {
        let inst = Instrument::new(InstrumentConfig::default());
        let m = preset("mirror").unwrap();
        let pose = SamplePose {
            theta: 30.0,
            phi: 0.0,
        };
        let peak = DetectorPos {
            theta: 60.0,
            phi: 180.0,
        };
        let far = DetectorPos {
            theta: 150.0,
            phi: 0.0,
        };
        let a = inst.reading(&m, pose, peak, 1e-6, true, None, 1.0, &[1]);
        let b = inst.reading(&m, pose, far, 1e-6, true, None, 1.0, &[1]);
        assert!(a.range > b.range, "{a:?} {b:?}");
        let sat = inst.reading(&m, pose, peak, 1e-6, true, Some(0), 1.0, &[1]);
        assert_eq!(sat.status, SampleStatus::Saturated);
        let blind = DetectorPos {
            theta: 1.0,
            phi: 0.0,
        };
        let c = inst.reading(&m, pose, blind, 1e-6, true, None, 1.0, &[1]);
        assert_eq!((c.status, c.range), (SampleStatus::Blind, 0));
    }
}
