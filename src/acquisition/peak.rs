//! Finding the peak of a block in its stored coarse samples.
//!
//! The dense patch is centred where the *measurement* peaks, not on the geometric mirror or
//! straight-through direction: a redirecting film sends its beam elsewhere, and a rescan at the
//! mirror direction would miss it. The centre is a pure function of the stored samples (no
//! device state, no time), so a resumed scan puts its patch exactly where the uninterrupted run
//! did.

use crate::bsdf::Dir;
use crate::store::codec::{StoredSample, FLAG_BLIND};
use glam::DVec3;

/// The peak direction of a set of coarse samples: the value-weighted centroid of the samples
/// within `radius_deg` of the largest one that reach at least half of it. `None` if no sample
/// is usable (all blind or non-finite).
///
/// The largest value picks the lobe; the centroid then places the centre between coarse paths
/// instead of on the one path that happened to pass closest. Ties go to the earlier sample, so
/// the result does not depend on anything but the samples and their order.
pub fn find_peak(samples: &[StoredSample], radius_deg: f64) -> Option<Dir> {
    let usable = |s: &&StoredSample| s.flags & FLAG_BLIND == 0 && s.bsdf.is_finite();
    let best =
        samples
            .iter()
            .filter(usable)
            .fold(None, |acc: Option<&StoredSample>, s| match acc {
                Some(b) if b.bsdf >= s.bsdf => Some(b),
                _ => Some(s),
            })?;
    let centre = best.outgoing.dir();
    let cos_r = radius_deg.to_radians().cos();
    let half = best.bsdf / 2.0;
    let mut sum = DVec3::ZERO;
    for s in samples.iter().filter(usable) {
        let d = s.outgoing.dir();
        if s.bsdf >= half && d.vec().dot(centre.vec()) >= cos_r {
            sum += d.vec() * s.bsdf;
        }
    }
    Dir::new(sum).or(Some(centre))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::Angles;

    fn s(theta: f64, phi: f64, bsdf: f64, flags: u8) -> StoredSample {
        StoredSample {
            seq: 0,
            time_s: 0.0,
            outgoing: Angles::new(theta, phi),
            raw: 0.0,
            range: 0,
            bsdf,
            flags,
        }
    }

    #[test]
    fn centroid_lies_between_paths_and_blind_samples_are_ignored() {
        // A Gaussian lobe centred at (20, 45) sampled on two rings at 18.5 and 21.5.
        let c = Angles::new(20.0, 45.0).dir();
        let mut v = Vec::new();
        for t in [18.5, 21.5, 30.0] {
            for k in 0..360 {
                let a = Angles::new(t, k as f64);
                let ang = a.dir().angle_to(c).to_degrees();
                v.push(s(t, k as f64, 10.0 * (-(ang / 2.0).powi(2)).exp(), 0));
            }
        }
        v.push(s(60.0, 0.0, 1e6, FLAG_BLIND));
        let p = find_peak(&v, 4.0).unwrap();
        assert!(p.angle_to(c).to_degrees() < 0.3, "{:?}", p.angles());
        // Pure function: same input, same answer.
        assert_eq!(find_peak(&v, 4.0), Some(p));
        assert_eq!(find_peak(&[s(1.0, 0.0, 1.0, FLAG_BLIND)], 4.0), None);
        assert_eq!(find_peak(&[], 4.0), None);
    }
}
