//! Klems angle bases (Full, Half, Quarter, or one defined in a file) and Klems matrices.
//!
//! A basis is a list of theta rings on one hemisphere, each split into equal phi patches, the
//! first patch of a ring centred on phi = 0 (so patch 0 spans ±180/n degrees). Lookup follows
//! RADIANCE's libBSDF exactly, because a patch boundary decides which matrix value a renderer
//! uses: theta is measured from the normal of the hemisphere the vector points into
//! (`acos |z|`), a vector on a ring's lower bound belongs to that ring, and the phi index is
//! `floor(phi * n / 360 + 0.5)` with `n` wrapping to 0. An **outgoing** vector is looked up as
//! it is; an **incident** vector is reversed first (the patch is where the light travels to).

use super::geom::{Component, Dir, Side};
use std::f64::consts::PI;

/// One theta ring of a Klems basis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ring {
    /// Lower theta bound, degrees from the normal.
    pub theta_min: f64,
    /// Upper theta bound, degrees.
    pub theta_max: f64,
    /// Patches in this ring.
    pub n_phi: usize,
}

/// A Klems angle basis: rings from the normal to the horizon.
#[derive(Clone, Debug, PartialEq)]
pub struct KlemsBasis {
    name: String,
    rings: Vec<Ring>,
    /// Index of the first patch of each ring.
    offsets: Vec<usize>,
}

/// Why a basis definition was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BasisError {
    #[error("angle basis {name}: {why}")]
    Invalid { name: String, why: String },
}

const FULL: [(f64, usize); 9] = [
    (0.0, 1),
    (5.0, 8),
    (15.0, 16),
    (25.0, 20),
    (35.0, 24),
    (45.0, 24),
    (55.0, 24),
    (65.0, 16),
    (75.0, 12),
];
const HALF: [(f64, usize); 7] = [
    (0.0, 1),
    (6.5, 8),
    (19.5, 12),
    (32.5, 16),
    (45.5, 20),
    (58.5, 12),
    (71.5, 8),
];
const QUARTER: [(f64, usize); 5] = [(0.0, 1), (9.0, 8), (27.0, 12), (45.0, 12), (63.0, 8)];

impl KlemsBasis {
    /// LBNL/Klems Full, 145 patches.
    pub fn full() -> KlemsBasis {
        Self::standard("LBNL/Klems Full", &FULL)
    }
    /// LBNL/Klems Half, 77 patches.
    pub fn half() -> KlemsBasis {
        Self::standard("LBNL/Klems Half", &HALF)
    }
    /// LBNL/Klems Quarter, 41 patches.
    pub fn quarter() -> KlemsBasis {
        Self::standard("LBNL/Klems Quarter", &QUARTER)
    }

    fn standard(name: &str, lower: &[(f64, usize)]) -> KlemsBasis {
        let rings = lower
            .iter()
            .enumerate()
            .map(|(k, &(t, n))| Ring {
                theta_min: t,
                theta_max: lower.get(k + 1).map_or(90.0, |r| r.0),
                n_phi: n,
            })
            .collect();
        // The tables above are valid by construction.
        Self::from_rings(name, rings).unwrap_or_else(|_| unreachable!())
    }

    /// A standard basis by its LBNL name (`LBNL/Klems Full`, `... Half`, `... Quarter`).
    pub fn by_name(name: &str) -> Option<KlemsBasis> {
        match name.trim() {
            "LBNL/Klems Full" => Some(Self::full()),
            "LBNL/Klems Half" => Some(Self::half()),
            "LBNL/Klems Quarter" => Some(Self::quarter()),
            _ => None,
        }
    }

    /// A basis from explicit rings (as an XML `AngleBasis` defines one). Rings must start at
    /// theta 0 with one patch, be contiguous, increase, and end at 90.
    pub fn from_rings(name: &str, rings: Vec<Ring>) -> Result<KlemsBasis, BasisError> {
        let bad = |why: String| BasisError::Invalid {
            name: name.to_string(),
            why,
        };
        if rings.is_empty() {
            return Err(bad("no rings".into()));
        }
        if rings[0].theta_min != 0.0 {
            return Err(bad(format!(
                "first ring starts at {} instead of 0",
                rings[0].theta_min
            )));
        }
        let mut offsets = Vec::with_capacity(rings.len());
        let mut total = 0usize;
        for (k, r) in rings.iter().enumerate() {
            if !(r.theta_min.is_finite() && r.theta_max.is_finite())
                || r.theta_max <= r.theta_min
                || r.theta_max > 90.0
            {
                return Err(bad(format!(
                    "ring {k} has bounds {}..{}",
                    r.theta_min, r.theta_max
                )));
            }
            if k > 0 && (r.theta_min - rings[k - 1].theta_max).abs() > 1e-9 {
                return Err(bad(format!(
                    "ring {k} does not start where ring {} ends",
                    k - 1
                )));
            }
            if r.n_phi == 0 || r.n_phi > 100_000 {
                return Err(bad(format!("ring {k} has {} patches", r.n_phi)));
            }
            offsets.push(total);
            total += r.n_phi;
        }
        let last = rings[rings.len() - 1].theta_max;
        if (last - 90.0).abs() > 1e-9 {
            return Err(bad(format!("last ring ends at {last} instead of 90")));
        }
        Ok(KlemsBasis {
            name: name.to_string(),
            rings,
            offsets,
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn rings(&self) -> &[Ring] {
        &self.rings
    }
    /// Number of patches.
    pub fn len(&self) -> usize {
        self.offsets.last().copied().unwrap_or(0) + self.rings.last().map_or(0, |r| r.n_phi)
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The ring and the phi index of patch `k`.
    fn ring_of(&self, k: usize) -> (usize, usize) {
        let ring = match self.offsets.binary_search(&k) {
            Ok(r) => r,
            Err(r) => r - 1,
        };
        (ring, k - self.offsets[ring])
    }

    /// The patch a vector travels into, seen on its own hemisphere (RADIANCE's lookup):
    /// theta = acos |z|, phi = atan2(y, x).
    fn patch_of_vec(&self, x: f64, y: f64, z: f64) -> usize {
        let pol = (180.0 / PI) * z.abs().min(1.0).acos();
        let mut azi = (180.0 / PI) * y.atan2(x);
        if azi < 0.0 {
            azi += 360.0;
        }
        let mut li = 0;
        while li + 1 < self.rings.len() && self.rings[li + 1].theta_min <= pol {
            li += 1;
        }
        let n = self.rings[li].n_phi;
        let mut j = ((1.0 / 360.0) * azi * n as f64 + 0.5) as usize;
        if j >= n {
            j = 0;
        }
        self.offsets[li] + j
    }

    /// The patch of an outgoing direction.
    pub fn outgoing_patch(&self, outgoing: Dir) -> usize {
        self.patch_of_vec(outgoing.x(), outgoing.y(), outgoing.z())
    }

    /// The patch of an incident direction: the patch its reversed vector travels into.
    pub fn incident_patch(&self, incident: Dir) -> usize {
        self.patch_of_vec(-incident.x(), -incident.y(), -incident.z())
    }

    /// Theta and phi (degrees) of patch `k`'s centre: ring middle (0 for the polar cap) and
    /// phi 360 j / n.
    fn centre_angles(&self, k: usize) -> (f64, f64) {
        let (ring, j) = self.ring_of(k);
        let r = self.rings[ring];
        let theta = if r.theta_min == 0.0 {
            0.0
        } else {
            0.5 * (r.theta_min + r.theta_max)
        };
        (theta, 360.0 * j as f64 / r.n_phi as f64)
    }

    /// The centre direction of outgoing patch `k` on side `side`.
    pub fn outgoing_centre(&self, k: usize, side: Side) -> Dir {
        let (t, p) = self.centre_angles(k);
        let (st, ct) = t.to_radians().sin_cos();
        let (sp, cp) = p.to_radians().sin_cos();
        Dir::from_unit(glam::DVec3::new(st * cp, st * sp, side.sign() * ct))
    }

    /// The centre direction of incident patch `k` for a source on side `side` (the reverse of
    /// the outgoing centre on the other side).
    pub fn incident_centre(&self, k: usize, side: Side) -> Dir {
        self.outgoing_centre(k, side.other()).reversed()
    }

    /// Projected solid angle of patch `k`: pi (sin² theta_max − sin² theta_min) / n.
    /// The patches of a basis sum to pi.
    pub fn projected_solid_angle(&self, k: usize) -> f64 {
        let (ring, _) = self.ring_of(k);
        let r = self.rings[ring];
        let s1 = r.theta_max.to_radians().sin();
        let s0 = r.theta_min.to_radians().sin();
        PI * (s1 * s1 - s0 * s0) / r.n_phi as f64
    }
}

/// A Klems matrix for one component: one value (BSDF, 1/sr) per (outgoing, incident) patch.
#[derive(Clone, Debug, PartialEq)]
pub struct KlemsMatrix {
    /// Basis of the incident patches (an XML `ColumnAngleBasis`).
    pub incident_basis: KlemsBasis,
    /// Basis of the outgoing patches (an XML `RowAngleBasis`).
    pub outgoing_basis: KlemsBasis,
    /// Row-major, one row per outgoing patch: `values[o * n_incident + i]`.
    values: Vec<f64>,
}

impl KlemsMatrix {
    /// Wraps values laid out `values[o * n_incident + i]`; `None` if the count is wrong.
    pub fn new(incident: KlemsBasis, outgoing: KlemsBasis, values: Vec<f64>) -> Option<Self> {
        (values.len() == incident.len() * outgoing.len()).then_some(KlemsMatrix {
            incident_basis: incident,
            outgoing_basis: outgoing,
            values,
        })
    }

    /// Samples `f(incident, outgoing)` at patch centres for `component` (both bases `basis`).
    /// Patch averages would be closer to what `bsdf2klems` does; centres keep this exact and
    /// cheap, and fits that need averages can build the values themselves.
    pub fn from_fn(
        basis: &KlemsBasis,
        component: Component,
        f: impl Fn(Dir, Dir) -> f64,
    ) -> KlemsMatrix {
        let n = basis.len();
        let mut values = vec![0.0; n * n];
        for o in 0..n {
            let od = basis.outgoing_centre(o, component.detector());
            for i in 0..n {
                let id = basis.incident_centre(i, component.source);
                values[o * n + i] = f(id, od);
            }
        }
        KlemsMatrix {
            incident_basis: basis.clone(),
            outgoing_basis: basis.clone(),
            values,
        }
    }

    pub fn n_incident(&self) -> usize {
        self.incident_basis.len()
    }
    pub fn n_outgoing(&self) -> usize {
        self.outgoing_basis.len()
    }
    /// All values, `values[o * n_incident + i]`.
    pub fn values(&self) -> &[f64] {
        &self.values
    }
    /// The value for outgoing patch `o` and incident patch `i`.
    pub fn get(&self, o: usize, i: usize) -> f64 {
        self.values[o * self.n_incident() + i]
    }

    /// The BSDF for a pair of directions (the caller picks the component's matrix).
    pub fn eval(&self, incident: Dir, outgoing: Dir) -> f64 {
        let i = self.incident_basis.incident_patch(incident);
        let o = self.outgoing_basis.outgoing_patch(outgoing);
        self.get(o, i)
    }

    /// Exact hemispherical integral for `incident`: sum over outgoing patches of value times
    /// projected solid angle.
    pub fn hemispherical(&self, incident: Dir) -> f64 {
        let i = self.incident_basis.incident_patch(incident);
        (0..self.n_outgoing())
            .map(|o| self.get(o, i) * self.outgoing_basis.projected_solid_angle(o))
            .sum()
    }

    /// The integral over incident directions of `f(i, outgoing) |cos theta_i|`: what the
    /// reverse transmission direction integrates to when this matrix answers it by
    /// reciprocity (the query's incident vector is this matrix's outgoing one).
    pub fn hemispherical_reverse(&self, outgoing: Dir) -> f64 {
        let o = self.outgoing_basis.outgoing_patch(outgoing);
        (0..self.n_incident())
            .map(|i| self.get(o, i) * self.incident_basis.projected_solid_angle(i))
            .sum()
    }

    /// The same data answering the reverse direction (reciprocity): incident and outgoing
    /// swap roles.
    pub fn transposed(&self) -> KlemsMatrix {
        let (ni, no) = (self.n_incident(), self.n_outgoing());
        let mut values = vec![0.0; ni * no];
        for o in 0..no {
            for i in 0..ni {
                values[i * no + o] = self.values[o * ni + i];
            }
        }
        KlemsMatrix {
            incident_basis: self.outgoing_basis.clone(),
            outgoing_basis: self.incident_basis.clone(),
            values,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::geom::{Angles, Hemisphere};

    #[test]
    fn sizes_and_solid_angles() {
        for (b, n) in [
            (KlemsBasis::full(), 145),
            (KlemsBasis::half(), 77),
            (KlemsBasis::quarter(), 41),
        ] {
            assert_eq!(b.len(), n);
            let total: f64 = (0..n).map(|k| b.projected_solid_angle(k)).sum();
            assert!((total - PI).abs() < 1e-12, "{}", b.name());
        }
    }

    #[test]
    fn ring_edges_and_phi_wrap() {
        let b = KlemsBasis::full();
        let o = |t: f64, p: f64| b.outgoing_patch(Angles::new(t, p).dir());
        assert_eq!(o(0.0, 0.0), 0);
        assert_eq!(o(4.999, 0.0), 0);
        assert_eq!(o(5.001, 0.0), 1);
        assert_eq!(o(14.999, 0.0), 1);
        assert_eq!(o(15.001, 0.0), 9);
        assert_eq!(o(89.9, 0.0), 145 - 12);
        // Ring 1 has 8 patches: patch 0 spans ±22.5 degrees.
        assert_eq!(o(10.0, 22.4), 1);
        assert_eq!(o(10.0, 22.6), 2);
        assert_eq!(o(10.0, 337.6), 1);
        assert_eq!(o(10.0, 337.4), 8);
        // The back hemisphere uses theta from -Z with the same phi.
        assert_eq!(o(170.0, 22.4), 1);
        // Incident lookup reverses the vector: a source at phi 0 lands in the phi 180 patch.
        let i = b.incident_patch(Angles::new(170.0, 0.0).dir());
        assert_eq!(i, 1 + 4);
    }

    #[test]
    fn centres_look_up_to_themselves() {
        for b in [
            KlemsBasis::full(),
            KlemsBasis::half(),
            KlemsBasis::quarter(),
        ] {
            for k in 0..b.len() {
                for side in [Side::Front, Side::Back] {
                    assert_eq!(b.outgoing_patch(b.outgoing_centre(k, side)), k);
                    assert_eq!(b.incident_patch(b.incident_centre(k, side)), k);
                    assert_eq!(b.incident_centre(k, side).side(), side);
                }
            }
        }
    }

    #[test]
    fn from_fn_and_hemispherical_of_lambertian() {
        let b = KlemsBasis::full();
        let c = Component::new(Side::Front, Hemisphere::Reflection);
        let m = KlemsMatrix::from_fn(&b, c, |_, _| 0.3 / PI);
        let h = m.hemispherical(Dir::FRONT_NORMAL);
        assert!((h - 0.3).abs() < 1e-12);
        let t = m.transposed();
        assert_eq!(t.get(3, 7), m.get(7, 3));
    }

    #[test]
    fn bad_rings_are_refused() {
        let r = |a: f64, b: f64, n| Ring {
            theta_min: a,
            theta_max: b,
            n_phi: n,
        };
        assert!(KlemsBasis::from_rings("x", vec![]).is_err());
        assert!(KlemsBasis::from_rings("x", vec![r(0.0, 45.0, 1)]).is_err());
        assert!(KlemsBasis::from_rings("x", vec![r(0.0, 45.0, 1), r(50.0, 90.0, 4)]).is_err());
        assert!(KlemsBasis::from_rings("x", vec![r(0.0, 45.0, 1), r(45.0, 90.0, 0)]).is_err());
        assert!(KlemsBasis::from_rings("x", vec![r(0.0, 45.0, 1), r(45.0, 90.0, 4)]).is_ok());
    }
}
