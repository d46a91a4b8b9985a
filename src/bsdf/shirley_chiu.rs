//! The Shirley-Chiu concentric map between the unit square and the unit disk, used with the
//! projection of a hemisphere onto its base disk: equal areas on the square are equal
//! projected solid angles on the hemisphere (pi / cells per hemisphere).
//!
//! Orientation and region boundaries follow RADIANCE's libBSDF (`SDsquare2disk` /
//! `SDdisk2square`): square `(0.5, 0.5)` is the disk centre, square x grows with disk x and
//! square y with disk y, and the four wedges meet on the diagonals. The tensor-tree lookup
//! (`bsdf::ttree`) depends on this orientation cell for cell; the interop tests compare trees
//! RADIANCE built against goniod's lookup, which is how the orientation is verified.

use super::geom::{Dir, Hemisphere};
use std::f64::consts::{FRAC_PI_4, PI};

/// Maps a point of the unit square `[0,1]^2` to the unit disk.
pub fn square_to_disk(sx: f64, sy: f64) -> (f64, f64) {
    let a = 2.0 * sx - 1.0;
    let b = 2.0 * sy - 1.0;
    // Four wedges, counter-clockwise from the +x wedge, as RADIANCE splits them.
    let (r, phi) = if a > -b && a > b {
        (a, FRAC_PI_4 * (b / a))
    } else if a > -b && a <= b {
        (b, FRAC_PI_4 * (2.0 - a / b))
    } else if a <= -b && a < b {
        (-a, FRAC_PI_4 * (4.0 + b / a))
    } else if b != 0.0 {
        (-b, FRAC_PI_4 * (6.0 - a / b))
    } else {
        (-b, 0.0)
    };
    (r * phi.cos(), r * phi.sin())
}

/// Maps a point of the unit disk to the unit square (inverse of [`square_to_disk`]).
pub fn disk_to_square(x: f64, y: f64) -> (f64, f64) {
    let r = (x * x + y * y).sqrt();
    let mut phi = y.atan2(x);
    if phi < -FRAC_PI_4 {
        phi += 2.0 * PI; // now in [-pi/4, 7pi/4]
    }
    let (a, b) = if phi <= FRAC_PI_4 {
        (r, phi * r / FRAC_PI_4)
    } else if phi <= 3.0 * FRAC_PI_4 {
        (-(phi - PI / 2.0) * r / FRAC_PI_4, r)
    } else if phi <= 5.0 * FRAC_PI_4 {
        (-r, -(phi - PI) * r / FRAC_PI_4)
    } else {
        ((phi - 3.0 * PI / 2.0) * r / FRAC_PI_4, -r)
    };
    ((a + 1.0) * 0.5, (b + 1.0) * 0.5)
}

/// The square point of a direction's projection onto the base disk (its z is dropped, so
/// both hemispheres share one square).
pub fn dir_to_square(d: Dir) -> (f64, f64) {
    disk_to_square(d.x(), d.y())
}

/// The direction on side `up` (+1 front, −1 back) for square point `(sx, sy)`.
pub fn square_to_dir_on(sx: f64, sy: f64, up: f64) -> Dir {
    let (x, y) = square_to_disk(sx, sy);
    let z = (1.0 - x * x - y * y).max(0.0).sqrt();
    Dir::from_xyz(x, y, up * z).unwrap_or(Dir::FRONT_NORMAL)
}

/// The direction in hemisphere `kind` (relative to `incident`'s side) for square point `(sx, sy)`.
pub fn square_to_dir(incident: Dir, kind: Hemisphere, sx: f64, sy: f64) -> Dir {
    let up = incident.side().sign()
        * match kind {
            Hemisphere::Reflection => 1.0,
            Hemisphere::Transmission => -1.0,
        };
    square_to_dir_on(sx, sy, up)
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
    fn orientation_is_radiance_s() {
        // Centre to centre; square x follows disk x, square y follows disk y.
        let (x, y) = square_to_disk(0.5, 0.5);
        assert!(x.abs() < 1e-12 && y.abs() < 1e-12);
        let (x, y) = square_to_disk(1.0, 0.5);
        assert!((x - 1.0).abs() < 1e-12 && y.abs() < 1e-12);
        let (x, y) = square_to_disk(0.5, 1.0);
        assert!(x.abs() < 1e-12 && (y - 1.0).abs() < 1e-12);
        let (x, y) = square_to_disk(0.0, 0.5);
        assert!((x + 1.0).abs() < 1e-12 && y.abs() < 1e-12);
        let (x, y) = square_to_disk(0.5, 0.0);
        assert!(x.abs() < 1e-12 && (y + 1.0).abs() < 1e-12);
        // A corner lands on the diagonal.
        let (x, y) = square_to_disk(1.0, 1.0);
        assert!((x - y).abs() < 1e-12 && (x * x + y * y - 1.0).abs() < 1e-12);
    }

    #[test]
    fn equal_areas() {
        // The map preserves area up to the factor pi: the quarter square [0.5,1]^2 covers the
        // first quadrant wedge... check by counting disk points falling in each square quadrant.
        let n = 200;
        let mut counts = [0usize; 4];
        for i in 0..n {
            for j in 0..n {
                let (x, y) = (
                    2.0 * (i as f64 + 0.5) / n as f64 - 1.0,
                    2.0 * (j as f64 + 0.5) / n as f64 - 1.0,
                );
                if x * x + y * y >= 1.0 {
                    continue;
                }
                let (u, v) = disk_to_square(x, y);
                let q = (u >= 0.75) as usize + 2 * (v >= 0.75) as usize;
                counts[q] += 1;
            }
        }
        // Region u>=0.75 & v>=0.75 is 1/16 of the square, so 1/16 of the disk.
        let total: usize = counts.iter().sum();
        let frac = counts[3] as f64 / total as f64;
        assert!((frac - 1.0 / 16.0).abs() < 2e-3, "{frac}");
    }

    #[test]
    fn lambertian_integrates_to_its_albedo() {
        let r = integrate_hemisphere(Dir::FRONT_NORMAL, Hemisphere::Reflection, 64, |_| 0.5 / PI);
        assert!((r - 0.5).abs() < 1e-12);
    }
}
