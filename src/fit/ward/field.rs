//! The interpolated lobes of one incident direction as a field that is cheap to evaluate
//! at many outgoing directions: what the lobe fit (its residuals) and the interpolated
//! model (tensor-tree output) both evaluate.

use super::lobe::{self as lobes, fast_exp, Lobe};
use crate::bsdf::geom::Dir;
use glam::DVec3;

/// Exponent below which a lobe's contribution is dropped (e^-20 ~ 2e-9 of its peak).
const CUTOFF: f64 = -20.0;

/// The interpolated lobes of one incident direction, with a spatial index for evaluation.
///
/// An interpolated set holds hundreds of lobes, and a tensor tree evaluates it at hundreds of
/// thousands of outgoing directions per incident cell (the builder super-samples every cell
/// that differs from a neighbour, which noise-level backgrounds do everywhere, with 4 or 16
/// calls each), and with a plain sum `exp` dominates a rank-4 run. Two things make an
/// evaluation cheap:
///
/// * **Broad lobes** (sigma at least [`BROAD_CELLS`] table spacings, ~14 degrees) are smooth
///   on the detector hemisphere's equal-area square, so their sum is tabulated once on a
///   `(TABLE + 1)^2` node grid and read back by Catmull-Rom interpolation: ~1e-3 of the
///   broad sum RMS, ~1% at worst where the square map has kinks (its diagonals, the rim).
///   At most a few dozen narrow lobes remain to be summed exactly.
/// * **Narrow lobes** are indexed: the square is cut into `BUCKETS x BUCKETS` cells, and each
///   cell lists the narrow lobes that reach it above [`CUTOFF`].
///
/// The peaks, which carry the peak height and FWHM a fit is judged by, are never
/// broad (peak sigma is capped at `LobeOptions::max_sigma_deg` = 12 degrees, and fitted
/// peaks of interest are far narrower), so they are always evaluated exactly.
#[derive(Debug)]
pub struct LobeField {
    pub lobes: Vec<Lobe>,
    /// Constant BSDF part (1/sr), added to the lobes (see [`LobeSet::diffuse`]).
    pub diffuse: f64,
    zsign: f64,
    buckets: Vec<Vec<u32>>,
    /// Sum of the broad lobes at the table nodes (row-major, y slowest), if tabulated.
    table: Vec<f32>,
    /// Per lobe, the cosine to its centre below which it is certainly dropped (its exponent
    /// below -40 in the plain sum, below [`CUTOFF`] in the bucketed one): a far lobe then
    /// costs a dot product, not a division and an `exp`. Same values as without it.
    far: Vec<f64>,
}

const BUCKETS: usize = 16;
/// Contributions below this fraction of the field's largest peak are left out of the bucket
/// lists (each is below ~1e-7 of the peak; a few dozen overlap anywhere).
const RELATIVE_CUT: f64 = 1e-7;
/// Table cells per side of the detector square.
const TABLE: usize = 64;
/// A lobe is tabulated when its sigma is at least this many (worst-case) node spacings.
const BROAD_CELLS: f64 = 4.0;
/// Fewer broad lobes than this are summed directly (the table costs `(TABLE + 1)^2` each).
const MIN_BROAD: usize = 12;

/// The largest angular spacing between neighbouring table nodes (radians): the equal-area
/// square stretches directions up to ~1.6 x the mean spacing `sqrt(2 pi) / TABLE` near the
/// horizon and along the map's diagonals.
fn table_spacing() -> f64 {
    1.6 * (2.0 * std::f64::consts::PI).sqrt() / TABLE as f64
}

/// Catmull-Rom weights at fraction `t` for nodes -1, 0, 1, 2.
#[inline]
fn catmull_rom(t: f64) -> [f64; 4] {
    let (t2, t3) = (t * t, t * t * t);
    [
        0.5 * (-t3 + 2.0 * t2 - t),
        0.5 * (3.0 * t3 - 5.0 * t2 + 2.0),
        0.5 * (-3.0 * t3 + 4.0 * t2 + t),
        0.5 * (t3 - t2),
    ]
}

/// The sum of the broad lobes at the `(TABLE + 1)^2` table nodes (row-major, y slowest).
fn broad_table(lobes: &[Lobe], is_broad: &dyn Fn(&Lobe) -> bool, zsign: f64) -> Vec<f32> {
    let m = TABLE + 1;
    let mut table = vec![0f32; m * m];
    let broad: Vec<&Lobe> = lobes.iter().filter(|l| is_broad(l)).collect();
    for iy in 0..m {
        for ix in 0..m {
            let w = lobes::from_square(ix as f64 / TABLE as f64, iy as f64 / TABLE as f64, zsign);
            table[iy * m + ix] = broad.iter().map(|l| l.value(w)).sum::<f64>() as f32;
        }
    }
    table
}

/// Per bucket of the `BUCKETS x BUCKETS` square, the narrow lobes that reach it.
///
/// A lobe reaches as far as its value stays above RELATIVE_CUT of the field's largest peak
/// (and at most to its own CUTOFF): weak background lobes then reach 2-3 sigma instead of
/// 6, which shortens the bucket lists several times over.
fn bucket_lists(lobes: &[Lobe], is_broad: &dyn Fn(&Lobe) -> bool, zsign: f64) -> Vec<Vec<u32>> {
    let n = BUCKETS;
    let pmax = lobes.iter().map(|l| l.peak).fold(0.0f64, f64::max);
    let reach: Vec<Option<(f64, f64, f64)>> = lobes
        .iter()
        .map(|l| {
            let cut = (RELATIVE_CUT * pmax / l.peak).ln().max(CUTOFF);
            if cut.is_nan() || cut >= 0.0 {
                return None; // never above the cut anywhere
            }
            let a = (1.0 + cut * l.r2).clamp(-1.0, 1.0).acos();
            let (s, c) = a.sin_cos();
            Some((s, c, a))
        })
        .collect();
    let mut buckets = vec![Vec::new(); n * n];
    for iy in 0..n {
        for ix in 0..n {
            let f = |a: f64, b: f64| lobes::from_square(a / n as f64, b / n as f64, zsign);
            let c = f(ix as f64 + 0.5, iy as f64 + 0.5);
            // The cell's angular radius: farthest corner or edge midpoint from the centre.
            let mut rho = 0.0f64;
            for (a, b) in [
                (0.0, 0.0),
                (1.0, 0.0),
                (0.0, 1.0),
                (1.0, 1.0),
                (0.5, 0.0),
                (0.0, 0.5),
                (1.0, 0.5),
                (0.5, 1.0),
            ] {
                let p = f(ix as f64 + a, iy as f64 + b);
                rho = rho.max(c.dot(p).clamp(-1.0, 1.0).acos());
            }
            let list = &mut buckets[iy * n + ix];
            let (sr, cr) = (rho * 1.05).min(std::f64::consts::PI).sin_cos();
            for (k, l) in lobes.iter().enumerate() {
                if is_broad(l) {
                    continue;
                }
                // angle <= rho + reach  <=>  cos(angle) >= cos(rho + reach), when the sum
                // is below pi (otherwise every direction is within reach).
                let Some((sk, ck, ak)) = reach[k] else {
                    continue;
                };
                let cos_sum = cr * ck - sr * sk;
                let sum_below_pi = (rho * 1.05) + ak < std::f64::consts::PI;
                if !sum_below_pi || l.dir.vec().dot(c) >= cos_sum {
                    list.push(k as u32);
                }
            }
        }
    }
    buckets
}

impl LobeField {
    /// The field of `lobes` alone.
    pub fn new(lobes: Vec<Lobe>) -> LobeField {
        LobeField::with_diffuse(lobes, 0.0)
    }

    /// The field of `lobes` plus a constant BSDF `diffuse`.
    pub fn with_diffuse(lobes: Vec<Lobe>, diffuse: f64) -> LobeField {
        let up = lobes.iter().filter(|l| l.dir.z() >= 0.0).count();
        let zsign = if 2 * up >= lobes.len() { 1.0 } else { -1.0 };
        if lobes.len() < 48 {
            let far = lobes
                .iter()
                .map(|l| lobes::far_cosine(l.r2, -40.0))
                .collect();
            return LobeField {
                lobes,
                diffuse,
                zsign,
                buckets: Vec::new(),
                table: Vec::new(),
                far,
            };
        }
        let broad_r2 = (BROAD_CELLS * table_spacing()).powi(2);
        let n_broad = lobes.iter().filter(|l| l.r2 >= broad_r2).count();
        let tabulate = n_broad >= MIN_BROAD;
        let is_broad = |l: &Lobe| tabulate && l.r2 >= broad_r2;
        let table = if tabulate {
            broad_table(&lobes, &is_broad, zsign)
        } else {
            Vec::new()
        };
        let buckets = bucket_lists(&lobes, &is_broad, zsign);
        let far = lobes
            .iter()
            .map(|l| lobes::far_cosine(l.r2, CUTOFF))
            .collect();
        LobeField {
            lobes,
            diffuse,
            zsign,
            buckets,
            table,
            far,
        }
    }

    /// Heap bytes held (lobes, bucket lists, table), for bounding caches of fields.
    pub fn bytes(&self) -> usize {
        std::mem::size_of::<LobeField>()
            + self.lobes.len() * std::mem::size_of::<Lobe>()
            + self
                .buckets
                .iter()
                .map(|b| b.capacity() * 4 + std::mem::size_of::<Vec<u32>>())
                .sum::<usize>()
            + self.table.len() * 4
            + self.far.len() * 8
    }

    /// Whether the broad lobes are tabulated (else every lobe is summed exactly).
    pub fn tabulated(&self) -> bool {
        !self.table.is_empty()
    }

    /// The tabulated broad sum at square coordinates `(sx, sy)`.
    fn broad_at(&self, sx: f64, sy: f64) -> f64 {
        let m = TABLE + 1;
        let (fx, fy) = (sx * TABLE as f64, sy * TABLE as f64);
        let (x0, y0) = (
            (fx.floor() as i64).clamp(0, TABLE as i64 - 1),
            (fy.floor() as i64).clamp(0, TABLE as i64 - 1),
        );
        let (wx, wy) = (
            catmull_rom((fx - x0 as f64).clamp(0.0, 1.0)),
            catmull_rom((fy - y0 as f64).clamp(0.0, 1.0)),
        );
        let mut s = 0.0;
        for (j, wyj) in wy.iter().enumerate() {
            let y = (y0 + j as i64 - 1).clamp(0, TABLE as i64) as usize;
            let row = &self.table[y * m..(y + 1) * m];
            let mut r = 0.0;
            for (i, wxi) in wx.iter().enumerate() {
                let x = (x0 + i as i64 - 1).clamp(0, TABLE as i64) as usize;
                r += wxi * row[x] as f64;
            }
            s += wyj * r;
        }
        s
    }

    /// DSF toward `w`: the lobes and the constant part.
    pub fn dsf(&self, w: DVec3) -> f64 {
        self.lobe_dsf(w) + self.diffuse * lobes::dsf_weight(w.z)
    }

    /// DSF of the lobes alone toward `w`.
    fn lobe_dsf(&self, w: DVec3) -> f64 {
        if self.buckets.is_empty() {
            // As `lobes::dsf`, term for term (a far lobe's value is exactly 0 there too).
            return self
                .lobes
                .iter()
                .zip(&self.far)
                .map(|(l, &far)| {
                    if l.dir.vec().dot(w) < far {
                        0.0
                    } else {
                        l.value(w)
                    }
                })
                .sum();
        }
        if w.z * self.zsign < 0.0 {
            return lobes::dsf(&self.lobes, w);
        }
        let n = BUCKETS;
        let (sx, sy) = lobes::to_square(w);
        let ix = ((sx * n as f64) as usize).min(n - 1);
        let iy = ((sy * n as f64) as usize).min(n - 1);
        let mut s = 0.0;
        for &k in &self.buckets[iy * n + ix] {
            let l = &self.lobes[k as usize];
            let d = l.dir.vec().dot(w);
            if d < self.far[k as usize] {
                continue;
            }
            let e = (d - 1.0) / l.r2;
            if e > CUTOFF {
                s += l.peak * fast_exp(e);
            }
        }
        if self.tabulated() {
            // Cubic interpolation may undershoot a little where the broad sum falls to zero.
            s += self.broad_at(sx, sy).max(0.0);
        }
        s
    }

    /// The BSDF toward `outgoing` (DSF divided as RADIANCE does, then `floor` applied).
    #[inline]
    pub fn bsdf(&self, outgoing: Dir, floor: f64) -> f64 {
        let w = outgoing.vec();
        lobes::dsf_to_bsdf(self.dsf(w), w).max(floor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::geom::Angles;

    #[test]
    fn indexed_field_matches_the_plain_sum() {
        let mut lobes = Vec::new();
        for k in 0..200 {
            let t = (k * 37 % 85) as f64;
            let p = (k * 53 % 360) as f64;
            let s = 0.5 + (k % 13) as f64;
            lobes.push(Lobe {
                dir: Angles::new(t, p).dir(),
                r2: s.to_radians().powi(2),
                peak: 1.0 + (k % 7) as f64,
            });
        }
        let f = LobeField::new(lobes.clone());
        assert!(!f.buckets.is_empty());
        for k in 0..2000 {
            let w = Angles::new((k * 7 % 900) as f64 / 10.0, (k * 131 % 3600) as f64 / 10.0)
                .dir()
                .vec();
            let (a, b) = (f.dsf(w), lobes::dsf(&lobes, w));
            // Each left-out lobe is below RELATIVE_CUT of the largest peak (7 here).
            assert!(
                (a - b).abs() <= 1e-7 * b.max(1e-3) + 200.0 * RELATIVE_CUT * 7.0,
                "{w:?}: {a} vs {b}"
            );
        }
    }

    #[test]
    fn fast_exp_matches_libm() {
        for k in 0..=4000 {
            let x = CUTOFF * k as f64 / 4000.0;
            let (a, b) = (fast_exp(x), x.exp());
            assert!((a / b - 1.0).abs() < 1e-8, "{x}: {a} vs {b}");
        }
    }

    #[test]
    fn tabulated_broad_lobes_match_the_plain_sum() {
        // Background-like lobes (sigma 10..40 degrees) plus a few narrow peaks.
        let mut lobes = Vec::new();
        for k in 0..120 {
            let t = (k * 37 % 88) as f64;
            let p = (k * 53 % 360) as f64;
            let s = 10.0 + (k % 31) as f64;
            lobes.push(Lobe {
                dir: Angles::new(t, p).dir(),
                r2: s.to_radians().powi(2),
                peak: 0.01 * (1.0 + (k % 7) as f64),
            });
        }
        for k in 0..5 {
            lobes.push(Lobe {
                dir: Angles::new(10.0 * k as f64, 40.0 * k as f64).dir(),
                r2: (1.0 + k as f64).to_radians().powi(2),
                peak: 5.0,
            });
        }
        let f = LobeField::new(lobes.clone());
        assert!(f.tabulated());
        let broad_r2 = (BROAD_CELLS * table_spacing()).powi(2);
        let (mut worst, mut scale, mut sq) = (0.0f64, 0.0f64, 0.0);
        for k in 0..20000 {
            let w = Angles::new((k * 7 % 899) as f64 / 10.0, (k * 131 % 3600) as f64 / 10.0)
                .dir()
                .vec();
            let broad: f64 = lobes
                .iter()
                .filter(|l| l.r2 >= broad_r2)
                .map(|l| l.value(w))
                .sum();
            let (a, b) = (f.dsf(w), lobes::dsf(&lobes, w));
            let e = (a - b).abs() / broad.max(1e-12);
            worst = worst.max(e);
            sq += e * e;
            scale = scale.max(broad);
        }
        assert!(scale > 0.0);
        // Worst where the equal-area map has kinks (its diagonals) and at the rim, ~1%;
        // typically ~1e-3.
        let rms = (sq / 20000.0).sqrt();
        assert!(
            worst < 2e-2 && rms < 2e-3,
            "broad sum error: worst {worst}, rms {rms}"
        );
    }
}
