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
use nalgebra::{Matrix4, Vector4};

/// The peak direction of a set of coarse samples. `None` if no sample is usable (all blind or
/// non-finite).
///
/// The largest value picks the lobe. Coarse paths rarely pass through its centre, so the centre
/// is then estimated from the samples within `radius_deg` of that maximum that reach a fifth
/// of it: a least-squares fit of an isotropic Gaussian (a paraboloid in log value on the
/// tangent plane, weighted by value so the noisy tails count less). If the fit is not a
/// maximum or lands outside the radius, the value-weighted centroid of the samples above half
/// the maximum is used instead. Ties go to the earlier sample, so the result depends only on
/// the samples and their order.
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
    let near: Vec<(DVec3, f64)> = samples
        .iter()
        .filter(usable)
        .map(|s| (s.outgoing.dir().vec(), s.bsdf))
        .filter(|(d, _)| d.dot(centre.vec()) >= cos_r)
        .collect();
    gaussian_centre(centre, &near, best.bsdf, radius_deg.to_radians())
        .or_else(|| centroid(centre, &near, best.bsdf))
}

/// Tangent basis at `c`.
fn basis(c: DVec3) -> (DVec3, DVec3) {
    let helper = if c.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let e1 = c.cross(helper).normalize();
    (e1, c.cross(e1))
}

fn gaussian_centre(c: Dir, near: &[(DVec3, f64)], max: f64, radius: f64) -> Option<Dir> {
    if max.is_nan() || max <= 0.0 {
        return None;
    }
    let (e1, e2) = basis(c.vec());
    let mut ata = Matrix4::<f64>::zeros();
    let mut aty = Vector4::<f64>::zeros();
    let mut n = 0;
    for &(d, v) in near {
        if v < 0.2 * max || v <= 0.0 {
            continue;
        }
        let w = d.dot(c.vec());
        let (u, t) = (d.dot(e1).atan2(w), d.dot(e2).atan2(w));
        let row = Vector4::new(1.0, u, t, u * u + t * t);
        ata += v * row * row.transpose();
        aty += v * v.ln() * row;
        n += 1;
    }
    if n < 6 {
        return None;
    }
    let x = ata.lu().solve(&aty)?;
    if x[3].is_nan() || x[3] >= 0.0 {
        return None;
    }
    let (u0, t0) = (-x[1] / (2.0 * x[3]), -x[2] / (2.0 * x[3]));
    let off = u0.hypot(t0);
    if off.is_nan() || off > radius {
        return None;
    }
    Dir::new(c.vec() + u0.tan() * e1 + t0.tan() * e2)
}

fn centroid(c: Dir, near: &[(DVec3, f64)], max: f64) -> Option<Dir> {
    let mut sum = DVec3::ZERO;
    for &(d, v) in near {
        if v >= max / 2.0 {
            sum += d * v;
        }
    }
    Dir::new(sum).or(Some(c))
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
        assert!(p.angle_to(c).to_degrees() < 0.01, "{:?}", p.angles());
        // Pure function: same input, same answer.
        assert_eq!(find_peak(&v, 4.0), Some(p));
        assert_eq!(find_peak(&[s(1.0, 0.0, 1.0, FLAG_BLIND)], 4.0), None);
        assert_eq!(find_peak(&[], 4.0), None);
    }
}
