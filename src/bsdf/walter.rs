//! The Walter et al. 2007 microfacet BSDF, exactly as RADIANCE's `lib/WalterBSDF.cal` defines it
//! (REFERENCE §4), so that a fitted parameter set renders unchanged in RADIANCE.
//!
//! Reflection applies where `iz * oz > 0`; everything else (including `iz * oz == 0`) takes the
//! transmission branch, as the `.cal` file's `if(iz*oz, ...)` does. Degenerate geometry that
//! RADIANCE would turn into a division by zero evaluates to 0 here.

use super::geom::{Component, Dir, Hemisphere, Side};
use super::Bsdf;
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// The nine parameters of `WalterBSDF.cal`. Serde names are the seed study's; the `.cal` names
/// are `kdinr, ksinr, f0r, alpha_r, ksint, sigma_i, sigma_o, f0t, alpha_t`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WalterParams {
    /// Diffuse reflectance weight (`kdinr`); the diffuse term is `kd / pi`.
    pub kd: f64,
    /// Specular reflection weight (`ksinr`).
    pub ksr: f64,
    /// Schlick Fresnel reflectance at normal incidence for reflection.
    pub f0r: f64,
    /// GGX roughness of the reflection lobe.
    pub alpha_r: f64,
    /// Specular transmission weight (`ksint`).
    pub kst: f64,
    /// Refractive index on the incident side (`sigma_i`).
    pub eta_i: f64,
    /// Refractive index on the outgoing side (`sigma_o`).
    pub eta_o: f64,
    /// Schlick Fresnel reflectance at normal incidence used in transmission.
    pub f0t: f64,
    /// GGX roughness of the transmission lobe.
    pub alpha_t: f64,
}

/// Strata per dimension of the microfacet-normal sampling in
/// [`WalterParams::hemispherical_front`].
const HEMI_STRATA: usize = 24;
/// Grid (|cos θo| strata, φ strata) of the transmitted pairs the microfacet sampling does not
/// cover.
const HEMI_BAND_MU: usize = 24;
const HEMI_BAND_PHI: usize = 48;

/// Microfacet normal `(ku, kv)` of an `n x n` stratification and its weight. The CDF
/// coordinate is u = 1 − (1 − s)² of a midpoint grid in s (weight du/ds = 2 (1 − s)), so the
/// strata crowd toward the distribution's long tail of steep facets, where grazing outgoing
/// directions make the integrand change fastest.
#[inline(always)]
fn ggx_stratum(a: f64, ku: usize, kv: usize, n: usize) -> (DVec3, f64) {
    let inv = 1.0 / n as f64;
    let s = (ku as f64 + 0.5) * inv;
    let u = 1.0 - (1.0 - s) * (1.0 - s);
    (ggx_normal(a, u, (kv as f64 + 0.5) * inv), 2.0 * (1.0 - s))
}

/// The GGX microfacet normal at `(u, v)` of the unit square under the inverse CDF of the
/// density D(m) m.z: tan² θm = α² u / (1 − u), φm = 2π v.
#[inline(always)]
fn ggx_normal(a: f64, u: f64, v: f64) -> DVec3 {
    let t2 = a * a * u / (1.0 - u);
    let cos = 1.0 / (1.0 + t2).sqrt();
    let sin = (1.0 - cos * cos).max(0.0).sqrt();
    let (s, c) = (2.0 * PI * v).sin_cos();
    DVec3::new(sin * c, sin * s, cos)
}

/// Smith G1 for GGX; `x` is a cosine to the normal (its sign does not matter).
#[inline(always)]
pub fn g1(x: f64, a: f64) -> f64 {
    let x2 = x * x;
    2.0 / (1.0 + (1.0 + a * a * (1.0 - x2) / x2).sqrt())
}

/// GGX normal distribution; `c` is the cosine of the normalised half vector to the normal.
#[inline(always)]
pub fn ggx_d(c: f64, a: f64) -> f64 {
    let a2 = a * a;
    let t = c * c * (a2 - 1.0) + 1.0;
    a2 / PI / (t * t)
}

/// Schlick's Fresnel approximation.
#[inline(always)]
pub fn schlick(w: f64, f0: f64) -> f64 {
    let m = 1.0 - w;
    let m2 = m * m;
    f0 + (1.0 - f0) * m2 * m2 * m
}

impl WalterParams {
    /// Names in the order RADIANCE's `.cal` file declares them, with the `.cal` spelling.
    pub const CAL_NAMES: [&'static str; 9] = [
        "kdinr", "ksinr", "f0r", "alpha_r", "ksint", "sigma_i", "sigma_o", "f0t", "alpha_t",
    ];

    /// Values in [`Self::CAL_NAMES`] order.
    pub fn to_array(&self) -> [f64; 9] {
        [
            self.kd,
            self.ksr,
            self.f0r,
            self.alpha_r,
            self.kst,
            self.eta_i,
            self.eta_o,
            self.f0t,
            self.alpha_t,
        ]
    }

    /// Checks that every parameter is finite and physically meaningful; names the first bad field.
    pub fn validate(&self) -> Result<(), String> {
        let names = [
            "kd", "ksr", "f0r", "alpha_r", "kst", "eta_i", "eta_o", "f0t", "alpha_t",
        ];
        for (n, v) in names.iter().zip(self.to_array()) {
            if !v.is_finite() {
                return Err(format!("{n}: not a finite number"));
            }
        }
        for (n, v) in [("kd", self.kd), ("ksr", self.ksr), ("kst", self.kst)] {
            if v < 0.0 {
                return Err(format!("{n}: must be >= 0, got {v}"));
            }
        }
        for (n, v) in [("alpha_r", self.alpha_r), ("alpha_t", self.alpha_t)] {
            if v <= 0.0 {
                return Err(format!("{n}: must be > 0, got {v}"));
            }
        }
        for (n, v) in [("eta_i", self.eta_i), ("eta_o", self.eta_o)] {
            if v <= 0.0 {
                return Err(format!("{n}: must be > 0, got {v}"));
            }
        }
        Ok(())
    }

    /// Reflection part (valid when `iz * oz > 0`).
    #[inline(always)]
    pub fn eval_reflection(&self, i: DVec3, o: DVec3) -> f64 {
        let h = i + o;
        let nf = 1.0 / h.length();
        let wih = i.dot(h) * nf;
        let htn = h.z * nf;
        let spec = schlick(wih, self.f0r)
            * ggx_d(htn, self.alpha_r)
            * g1(i.z, self.alpha_r)
            * g1(o.z, self.alpha_r)
            / (4.0 * i.z * o.z);
        let v = self.kd / PI + self.ksr * spec;
        if v.is_finite() {
            v
        } else {
            self.kd / PI
        }
    }

    /// Transmission part (valid when `iz * oz <= 0`).
    #[inline(always)]
    pub fn eval_transmission(&self, i: DVec3, o: DVec3) -> f64 {
        let h = -(self.eta_i * i + self.eta_o * o);
        let nf = 1.0 / h.length();
        let wih = i.dot(h) * nf;
        let woh = o.dot(h) * nf;
        let htn = h.z * nf;
        let denom = self.eta_i * wih + self.eta_o * woh;
        let lobe = (wih * woh / (i.z * o.z)).abs()
            * self.eta_o
            * self.eta_o
            * (1.0 - schlick(wih, self.f0t))
            * ggx_d(htn, self.alpha_t)
            * g1(i.z, self.alpha_t)
            * g1(o.z, self.alpha_t)
            / (denom * denom);
        let v = self.kst * lobe.max(0.0);
        if v.is_finite() {
            v
        } else {
            0.0
        }
    }

    /// The BSDF (1/sr) for unit vectors `i` (to the source) and `o` (to the detector).
    #[inline(always)]
    pub fn eval_vec(&self, i: DVec3, o: DVec3) -> f64 {
        if i.z * o.z > 0.0 {
            self.eval_reflection(i, o)
        } else {
            self.eval_transmission(i, o)
        }
    }

    /// Hemispherical reflectance or transmittance, ∫ f |cos θo| dω, for a unit `i` with
    /// `i.z > 0`.
    ///
    /// Microfacet normals m are drawn on an [`HEMI_STRATA`]² midpoint grid of the GGX
    /// distribution's inverse CDF (pdf D(m) m.z), each mapped to its reflected or refracted
    /// direction o and weighted by `f |o.z| / pdf(o)` with Walter's Jacobians (1 / (4 |o·m|)
    /// for reflection, η_o² |o·m| / (η_i i·m + η_o o·m)² for refraction). The ratio is
    /// smooth, so the estimate is accurate to ~1e-4 for any roughness. In transmission the
    /// model also answers pairs whose half vector −(η_i i + η_o o) is not a refracting
    /// microfacet (it points below the surface: outgoing directions in a band above the
    /// horizon); those values are summed on a grid of that band.
    pub fn hemispherical_front(&self, i: DVec3, kind: Hemisphere) -> f64 {
        let n = HEMI_STRATA;
        let inv = 1.0 / n as f64;
        match kind {
            Hemisphere::Reflection => {
                if self.ksr == 0.0 {
                    return self.kd;
                }
                let a = self.alpha_r;
                let mut sum = 0.0;
                for ku in 0..n {
                    for kv in 0..n {
                        let (m, wu) = ggx_stratum(a, ku, kv, n);
                        let c = i.dot(m);
                        if c <= 0.0 {
                            continue;
                        }
                        let o = 2.0 * c * m - i;
                        if o.z <= 0.0 {
                            continue;
                        }
                        let spec = self.eval_reflection(i, o) - self.kd / PI;
                        let pdf = ggx_d(m.z, a) * m.z / (4.0 * c);
                        if pdf > 0.0 && spec.is_finite() {
                            sum += wu * spec * o.z / pdf;
                        }
                    }
                }
                self.kd + sum * inv * inv
            }
            Hemisphere::Transmission => {
                if self.kst == 0.0 {
                    return 0.0;
                }
                let a = self.alpha_t;
                let eta = self.eta_i / self.eta_o;
                let covered = |o: DVec3| {
                    let h = -(self.eta_i * i + self.eta_o * o);
                    h.z > 0.0 && i.dot(h) > 0.0
                };
                let mut sum = 0.0;
                for ku in 0..n {
                    for kv in 0..n {
                        let (m, wu) = ggx_stratum(a, ku, kv, n);
                        let c = i.dot(m);
                        let k = 1.0 + eta * eta * (c * c - 1.0);
                        if c <= 0.0 || k < 0.0 {
                            continue;
                        }
                        let o = ((eta * c - k.sqrt()) * m - eta * i).normalize();
                        if o.z >= 0.0 || !covered(o) {
                            continue;
                        }
                        let om = o.dot(m);
                        let den = self.eta_i * c + self.eta_o * om;
                        let pdf =
                            ggx_d(m.z, a) * m.z * self.eta_o * self.eta_o * om.abs() / (den * den);
                        let f = self.eval_transmission(i, o);
                        if pdf > 0.0 && f.is_finite() {
                            sum += wu * f * (-o.z) / pdf;
                        }
                    }
                }
                // The pairs the sampling leaves out have h.z <= 0, that is |o.z| <= μb =
                // iz η_i / η_o: a band above the horizon, integrated on a midpoint grid in
                // (|o.z|, φ) whose edge is the band's own (pairs with i·h <= 0 give 0: the
                // Fresnel factor clamps them).
                let mu_b = (i.z * self.eta_i / self.eta_o).min(1.0);
                let (nm, np) = (HEMI_BAND_MU, HEMI_BAND_PHI);
                let mut rest = 0.0;
                for km in 0..nm {
                    let mu = mu_b * (km as f64 + 0.5) / nm as f64;
                    let r = (1.0 - mu * mu).max(0.0).sqrt();
                    for kp in 0..np {
                        let (sp, cp) = (2.0 * PI * (kp as f64 + 0.5) / np as f64).sin_cos();
                        let o = DVec3::new(r * cp, r * sp, -mu);
                        if !covered(o) {
                            rest += self.eval_transmission(i, o) * mu;
                        }
                    }
                }
                let rest = rest * mu_b / nm as f64 * 2.0 * PI / np as f64;
                sum * inv * inv + rest
            }
        }
    }

    /// Evaluates many pairs at once. The loop has no branches across samples' data layout and
    /// no allocation, so it vectorises and parallelises well; `out` must be as long as the inputs.
    pub fn eval_batch(&self, incident: &[DVec3], outgoing: &[DVec3], out: &mut [f64]) {
        let n = incident.len().min(outgoing.len()).min(out.len());
        for k in 0..n {
            out[k] = self.eval_vec(incident[k], outgoing[k]);
        }
    }

    /// A self-contained RADIANCE `.cal` text defining these parameters under `prefix` names and a
    /// function `name(ix,iy,iz,ox,oy,oz)`. With `prefix = ""` the names are the `.cal` file's own.
    pub fn cal_definitions(&self, prefix: &str) -> String {
        let mut s = String::new();
        for (n, v) in Self::CAL_NAMES.iter().zip(self.to_array()) {
            s.push_str(&format!("{prefix}{n} : {v:.17e};\n"));
        }
        s
    }
}

/// A Walter model as goniod stores it: one parameter set per source side. `front` answers a
/// source on +Z, `back` a source on −Z; a missing side evaluates to 0.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WalterModel {
    pub front: Option<WalterParams>,
    pub back: Option<WalterParams>,
}

impl WalterModel {
    /// One parameter set evaluated for any vectors, exactly as `rcalc -f WalterBSDF.cal` does.
    pub fn both_sides(p: WalterParams) -> WalterModel {
        WalterModel {
            front: Some(p),
            back: Some(p),
        }
    }

    fn params_for(&self, incident: Dir) -> Option<&WalterParams> {
        match incident.side() {
            Side::Front => self.front.as_ref(),
            Side::Back => self.back.as_ref(),
        }
    }

    /// A self-contained `.cal` file with the parameters and a `walter(ix,iy,iz,ox,oy,oz)`
    /// function that switches on the side of `iz` when both sets exist.
    pub fn to_cal(&self) -> String {
        let mut s = String::from(
            "{ Walter et al. 2007 BSDF written by goniod; same model as RADIANCE's WalterBSDF.cal }\n\
             { vectors normalised, pointing away from the surface }\n\
             s(x) : x*x;\nabs(x) : if(x, x, -x);\nnoneg(x) : if(x, x, 0);\n",
        );
        let zero = WalterParams {
            kd: 0.0,
            ksr: 0.0,
            f0r: 0.0,
            alpha_r: 0.1,
            kst: 0.0,
            eta_i: 1.0,
            eta_o: 1.5,
            f0t: 0.0,
            alpha_t: 0.1,
        };
        for (pfx, p) in [("F_", self.front), ("B_", self.back)] {
            let p = p.unwrap_or(zero);
            s.push_str(&p.cal_definitions(pfx));
            s.push_str(&cal_functions(pfx));
        }
        s.push_str("walter(ix,iy,iz,ox,oy,oz) : if(iz, F_walter(ix,iy,iz,ox,oy,oz), B_walter(ix,iy,iz,ox,oy,oz));\n");
        s
    }
}

/// The `.cal` functions of the model for parameters named with `p`.
fn cal_functions(p: &str) -> String {
    format!(
        "{p}Gr(x) : 2/(1 + sqrt(1 + s({p}alpha_r)*(1-s(x))/s(x)));\n\
{p}Fr(w) : {p}f0r + (1-{p}f0r)*(1-w)^5;\n\
{p}Dr(htn) : s({p}alpha_r)/PI/s( s(htn)*(s({p}alpha_r)-1) + 1 );\n\
{p}lobe3r(wihr,win,won,htn) : {p}Fr(wihr)*{p}Dr(htn)*{p}Gr(win)*{p}Gr(won) / (4*win*won);\n\
{p}lobe2r(ix,iy,iz,ox,oy,oz,htx,hty,htz,nf) : {p}lobe3r((ix*htx+iy*hty+iz*htz)*nf, iz, oz, htz*nf);\n\
{p}lobe1r(ix,iy,iz,ox,oy,oz,htx,hty,htz) : {p}lobe2r(ix,iy,iz,ox,oy,oz,htx,hty,htz, 1/sqrt(s(htx)+s(hty)+s(htz)));\n\
{p}Gt(x) : 2/(1 + sqrt(1 + s({p}alpha_t)*(1-s(x))/s(x)));\n\
{p}Ft(w) : {p}f0t + (1-{p}f0t)*(1-w)^5;\n\
{p}Dt(htn) : s({p}alpha_t)/PI/s( s(htn)*(s({p}alpha_t)-1) + 1 );\n\
{p}lobe3t(wiht,woht,win,won,htn) : abs(wiht*woht/(win*won)) * s({p}sigma_o)*(1-{p}Ft(wiht))*{p}Dt(htn)*{p}Gt(win)*{p}Gt(won) / s({p}sigma_i*wiht + {p}sigma_o*woht);\n\
{p}lobe2t(ix,iy,iz,ox,oy,oz,htx,hty,htz,nf) : {p}lobe3t((ix*htx+iy*hty+iz*htz)*nf, (ox*htx+oy*hty+oz*htz)*nf, iz, oz, htz*nf);\n\
{p}lobe1t(ix,iy,iz,ox,oy,oz,htx,hty,htz) : {p}lobe2t(ix,iy,iz,ox,oy,oz,htx,hty,htz, 1/sqrt(s(htx)+s(hty)+s(htz)));\n\
{p}walter(ix,iy,iz,ox,oy,oz) : if(iz*oz, {p}kdinr/PI + {p}ksinr*{p}lobe1r(ix,iy,iz,ox,oy,oz, ix+ox, iy+oy, iz+oz), \
{p}ksint*noneg({p}lobe1t(ix,iy,iz,ox,oy,oz, -{p}sigma_i*ix-{p}sigma_o*ox, -{p}sigma_i*iy-{p}sigma_o*oy, -{p}sigma_i*iz-{p}sigma_o*oz)));\n"
    )
}

impl Bsdf for WalterModel {
    fn eval(&self, incident: Dir, outgoing: Dir) -> f64 {
        match self.params_for(incident) {
            Some(p) => p.eval_vec(incident.vec(), outgoing.vec()),
            None => 0.0,
        }
    }

    fn components(&self) -> Vec<Component> {
        let mut v = Vec::new();
        for (side, p) in [(Side::Front, &self.front), (Side::Back, &self.back)] {
            if let Some(p) = p {
                if p.kd > 0.0 || p.ksr > 0.0 {
                    v.push(Component::new(side, Hemisphere::Reflection));
                }
                if p.kst > 0.0 && p.eta_o > p.eta_i {
                    v.push(Component::new(side, Hemisphere::Transmission));
                }
            }
        }
        v
    }

    fn describe(&self) -> String {
        "Walter et al. 2007 microfacet model".to_string()
    }

    /// The diffuse part exactly (`kd`), the specular lobes by stratified sampling of the
    /// GGX microfacet normals (see [`WalterParams::hemispherical_front`]): a few hundred model
    /// evaluations per call where a Shirley-Chiu grid fine enough for narrow lobes needs
    /// hundreds of thousands.
    fn hemispherical(&self, incident: Dir, kind: Hemisphere) -> f64 {
        let Some(p) = self.params_for(incident) else {
            return 0.0;
        };
        let i = incident.vec();
        if i.z.abs() < 1e-9 {
            return crate::bsdf::shirley_chiu::integrate_hemisphere(incident, kind, 128, |o| {
                self.eval(incident, o)
            });
        }
        // The formulas see z only through products of i and o together (squares, dot
        // products), so a source on -Z integrates as its mirror image on +Z.
        let i = if i.z < 0.0 {
            DVec3::new(i.x, i.y, -i.z)
        } else {
            i
        };
        p.hemispherical_front(i, kind)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::geom::Angles;

    /// The sampled hemispherical integrals agree with a fine grid (the reference) for broad
    /// and narrow lobes, both source sides, reflection and transmission.
    #[test]
    fn sampled_hemispherical_matches_a_fine_grid() {
        use crate::bsdf::shirley_chiu::integrate_hemisphere;
        let mut worst: f64 = 0.0;
        for (alpha_r, alpha_t, eta_o) in [(0.3, 0.4, 1.5), (0.08, 0.1, 1.52), (0.5, 0.6, 1.2)] {
            let p = WalterParams {
                kd: 0.2,
                ksr: 0.6,
                f0r: 0.04,
                alpha_r,
                kst: 0.7,
                eta_i: 1.0,
                eta_o,
                f0t: 0.04,
                alpha_t,
            };
            let m = WalterModel::both_sides(p);
            for theta in [0.0, 30.0, 60.0, 80.0, 150.0] {
                let i = Angles::new(theta, 40.0).dir();
                for kind in [Hemisphere::Reflection, Hemisphere::Transmission] {
                    let fast = m.hemispherical(i, kind);
                    let grid = integrate_hemisphere(i, kind, 1024, |o| m.eval(i, o));
                    let err = (fast - grid).abs();
                    worst = worst.max(err);
                    assert!(
                        err < 2e-3 * grid.max(0.05),
                        "alpha {alpha_r}/{alpha_t} eta {eta_o} theta {theta} {kind:?}: \
                         sampled {fast} grid {grid}"
                    );
                }
            }
        }
        println!("largest difference from the 1024 grid: {worst:.2e}");
    }

    fn glass() -> WalterParams {
        WalterParams {
            kd: 0.1,
            ksr: 1.0,
            f0r: 0.04,
            alpha_r: 0.1,
            kst: 0.8,
            eta_i: 1.0,
            eta_o: 1.5,
            f0t: 0.04,
            alpha_t: 0.2,
        }
    }

    #[test]
    fn reflection_is_reciprocal() {
        let p = glass();
        let i = Angles::new(30.0, 10.0).dir().vec();
        let o = Angles::new(50.0, 200.0).dir().vec();
        let a = p.eval_vec(i, o);
        let b = p.eval_vec(o, i);
        assert!((a - b).abs() < 1e-12 * a.max(1.0));
    }

    #[test]
    fn diffuse_only_is_kd_over_pi() {
        let mut p = glass();
        p.ksr = 0.0;
        let i = Angles::new(30.0, 10.0).dir().vec();
        let o = Angles::new(50.0, 200.0).dir().vec();
        assert!((p.eval_vec(i, o) - 0.1 / PI).abs() < 1e-15);
    }

    #[test]
    fn ratio_below_one_transmits_nothing() {
        let mut p = glass();
        p.eta_o = 0.9;
        for t in [0.0, 20.0, 50.0] {
            let i = Angles::new(t, 0.0).dir().vec();
            for to in [100.0, 150.0, 179.0] {
                let o = Angles::new(to, 180.0).dir().vec();
                assert_eq!(p.eval_transmission(i, o), 0.0);
            }
        }
    }

    #[test]
    fn transmission_peaks_near_refracted_direction() {
        let p = glass();
        // Normal incidence refracts straight through: the peak is at theta_out = 180.
        let i = DVec3::Z;
        let straight = p.eval_vec(i, DVec3::NEG_Z);
        let off = p.eval_vec(i, Angles::new(150.0, 0.0).dir().vec());
        assert!(straight > off && straight.is_finite());
    }

    #[test]
    fn hemispherical_conserves_energy_for_a_smooth_mirror() {
        // A smooth, fully reflecting lobe: close to 1 at normal incidence, never above it.
        let p = WalterParams {
            kd: 0.0,
            ksr: 1.0,
            f0r: 1.0,
            alpha_r: 0.02,
            kst: 0.0,
            eta_i: 1.0,
            eta_o: 1.5,
            f0t: 0.04,
            alpha_t: 0.2,
        };
        let m = WalterModel::both_sides(p);
        let r = m.hemispherical(Dir::FRONT_NORMAL, Hemisphere::Reflection);
        assert!(r > 0.97 && r < 1.01, "{r}");
        let r = m.hemispherical(Dir::BACK_NORMAL, Hemisphere::Reflection);
        assert!(r > 0.97 && r < 1.01, "{r}");
    }

    #[test]
    fn degenerate_geometry_is_finite() {
        let p = glass();
        let i = DVec3::new(1.0, 0.0, 0.0);
        for o in [DVec3::X, DVec3::NEG_X, DVec3::Z, DVec3::NEG_Z] {
            assert!(p.eval_vec(i, o).is_finite());
        }
    }
}
