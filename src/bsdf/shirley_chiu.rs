//! The Shirley-Chiu concentric map between the unit square and the unit disk, used with the
//! projection of a hemisphere onto its base disk: equal areas on the square are equal
//! projected solid angles on the hemisphere (pi / cells per hemisphere).
//!
//! TODO(issue 2): exact RADIANCE orientation (`SDsquare2disk` / `SDdisk2square`), verified by the
//! tensor-tree interop tests.

use super::geom::{Dir, Hemisphere};
use std::f64::consts::{FRAC_PI_4, PI};

/// Maps a point of the unit square `[0,1]^2` to the unit disk.
pub fn square_to_disk(sx: f64, sy: f64) -> (f64, f64) {
    let a = 2.0 * sx - 1.0;
    let b = 2.0 * sy - 1.0;
    let (r, phi) = if a == 0.0 && b == 0.0 {
        (0.0, 0.0)
    } else if a * a > b * b {
        (a, FRAC_PI_4 * (b / a))
    } else {
        (b, PI / 2.0 - FRAC_PI_4 * (a / b))
    };
    (r * phi.cos(), r * phi.sin())
}

/// Maps a point of the unit disk to the unit square (inverse of [`square_to_disk`]).
pub fn disk_to_square(x: f64, y: f64) -> (f64, f64) {
    let r = (x * x + y * y).sqrt();
    let mut phi = y.atan2(x);
    if phi < -FRAC_PI_4 {
        phi += 2.0 * PI;
    }
    let (a, b) = if phi < FRAC_PI_4 {
        (r, phi * r / FRAC_PI_4)
    } else if phi < 3.0 * FRAC_PI_4 {
        (-(phi - PI / 2.0) * r / FRAC_PI_4, r)
    } else if phi < 5.0 * FRAC_PI_4 {
        (-r, -(phi - PI) * r / FRAC_PI_4)
    } else {
        ((phi - 3.0 * PI / 2.0) * r / FRAC_PI_4, -r)
    };
    ((a + 1.0) * 0.5, (b + 1.0) * 0.5)
}

/// The direction in hemisphere `kind` (relative to `incident`'s side) for square point `(sx, sy)`.
pub fn square_to_dir(incident: Dir, kind: Hemisphere, sx: f64, sy: f64) -> Dir {
    let (x, y) = square_to_disk(sx, sy);
    let z = (1.0 - x * x - y * y).max(0.0).sqrt();
    let up = incident.side().sign()
        * match kind {
            Hemisphere::Reflection => 1.0,
            Hemisphere::Transmission => -1.0,
        };
    Dir::from_xyz(x, y, up * z).unwrap_or(Dir::FRONT_NORMAL)
}

/// Integrates `f(o) * |cos theta_o|` over the outgoing hemisphere on an `n x n` Shirley-Chiu grid
/// of cell centres, each standing for `pi / n^2` of projected solid angle.
pub fn integrate_hemisphere(
    incident: Dir,
    kind: Hemisphere,
    n: usize,
    f: impl Fn(Dir) -> f64,
) -> f64 {
    let mut sum = 0.0;
    let inv = 1.0 / n as f64;
    for iy in 0..n {
        for ix in 0..n {
            let o = square_to_dir(
                incident,
                kind,
                (ix as f64 + 0.5) * inv,
                (iy as f64 + 0.5) * inv,
            );
            sum += f(o);
        }
    }
    sum * PI * inv * inv
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_disk_round_trip() {
        for i in 0..50 {
            for j in 0..50 {
                let (sx, sy) = ((i as f64 + 0.5) / 50.0, (j as f64 + 0.5) / 50.0);
                let (x, y) = square_to_disk(sx, sy);
                let (u, v) = disk_to_square(x, y);
                assert!(
                    (u - sx).abs() < 1e-9 && (v - sy).abs() < 1e-9,
                    "{sx} {sy} -> {u} {v}"
                );
            }
        }
    }

    #[test]
    fn lambertian_integrates_to_its_albedo() {
        let r = integrate_hemisphere(Dir::FRONT_NORMAL, Hemisphere::Reflection, 64, |_| 0.5 / PI);
        assert!((r - 0.5).abs() < 1e-12);
    }
}
