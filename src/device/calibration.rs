//! Raw detector counts → BSDF (docs/protocol.md §6).
//!
//! `f = (counts − dark[r]) · gain[r] / (R · I_lamp · Ω · |cos θo|)`: the detector current
//! divided by the current the whole beam would give (`R · I_lamp`) times the projected solid
//! angle the detector subtends (`Ω · |cos θo|`), since `P_det = Φ_i · f · |cos θo| · Ω`. The acquisition engine owns the
//! bookkeeping (when to take darks, lamp references); this is the one formula, kept beside the
//! protocol that defines its inputs.

use crate::bsdf::geom::Dir;
use crate::device::goniometer::{DetectorInfo, DeviceError, Goniometer, RangeMode};

/// Everything needed to convert one raw sample.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    pub info: DetectorInfo,
    /// Dark counts per range (shutter closed).
    pub dark: Vec<f64>,
    /// Lamp monitor current for the data being converted, amperes.
    pub lamp_a: f64,
}

impl Calibration {
    /// The BSDF (1/sr) for `counts` in `range` toward `outgoing` (sample frame). `None` for an
    /// unknown range or a grazing direction where `|cos θo|` vanishes.
    pub fn bsdf(&self, counts: f64, range: u8, outgoing: Dir) -> Option<f64> {
        let den = self.denominator(range, outgoing)?;
        let dark = *self.dark.get(range as usize)?;
        Some((counts - dark) * self.info.gains[range as usize] / den)
    }

    /// Standard deviation of [`Self::bsdf`] for a true value `f`, from the device's noise model
    /// (`σ² = (rel · s)² + dark_sd²` in counts).
    pub fn sigma(&self, f: f64, range: u8, outgoing: Dir) -> Option<f64> {
        let den = self.denominator(range, outgoing)?;
        let g = *self.info.gains.get(range as usize)?;
        let s = f * den / g;
        let sd = (self.info.rel_noise * s).hypot(self.info.dark_sd);
        Some(sd * g / den)
    }

    fn denominator(&self, range: u8, outgoing: Dir) -> Option<f64> {
        self.info.gains.get(range as usize)?;
        let cos = outgoing.z().abs();
        let den = self.info.responsivity * self.lamp_a * self.info.solid_angle_sr * cos;
        (cos > 1e-6 && den > 0.0 && den.is_finite()).then_some(den)
    }
}

/// Dark counts per range: shutter closed, each range fixed in turn, one long read each.
/// Leaves the shutter open and the range on auto.
pub async fn measure_dark(
    g: &dyn Goniometer,
    integration_ms: f64,
) -> Result<Vec<f64>, DeviceError> {
    let ranges = g.detector_info().gains.len();
    g.set_shutter(false).await?;
    g.set_integration(integration_ms).await?;
    let mut dark = Vec::with_capacity(ranges);
    for r in 0..ranges {
        g.set_range(RangeMode::Fixed(r as u8)).await?;
        dark.push(g.read().await?.counts);
    }
    g.set_range(RangeMode::Auto).await?;
    g.set_shutter(true).await?;
    Ok(dark)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::geom::Angles;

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
        let c = Calibration {
            info,
            dark: vec![40.0, 43.0],
            lamp_a: 1e-6,
        };
        let o = Angles::new(60.0, 0.0).dir();
        // f = 5e-4: current = 1000 * 1e-6 * 5e-4 * 0.5 * 1e-4 = 2.5e-11 A = 2500 counts in range 1.
        let f = c.bsdf(2500.0 + 43.0, 1, o).unwrap();
        assert!((f - 5e-4).abs() < 1e-15, "{f}");
        assert!(c.bsdf(1.0, 5, o).is_none());
        let s = c.sigma(5e-4, 1, o).unwrap();
        assert!((s / 5e-4 - (0.02f64 * 2500.0).hypot(2.0) / 2500.0).abs() < 1e-9);
    }
}
