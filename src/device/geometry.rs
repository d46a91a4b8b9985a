//! Axis positions of the pgII and the RADIANCE vectors they stand for (docs/protocol.md §3).
//!
//! Pure and synchronous: the simulator and the driver both convert through this one module, so
//! a disagreement between the two sides about what an axis means cannot arise.
//!
//! The lab frame: the lamp is fixed on the lab's +Z axis (the beam travels from +Z toward the
//! origin, where the sample sits). The detector head moves on a sphere around the sample; its
//! two axes are `det_theta` (angle from the lamp direction, lab +Z) and `det_phi` (azimuth about
//! lab +Z, counter-clockwise from lab +X). The sample mount sets the incident direction with
//! two rotations: `sample_theta` and `sample_phi`.
//!
//! The map from the lab frame to the sample frame is `M = Rz(sample_phi) · Ry(sample_theta)`,
//! chosen so that the incident vector (the lamp direction, lab +Z, seen from the sample) has
//! RADIANCE angles exactly `(sample_theta, sample_phi)`, and the outgoing vector is
//! `M · d_lab(det_theta, det_phi)`.

use crate::bsdf::geom::{Angles, Dir};
use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

/// One of the four motor axes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    /// Sample tilt: the polar angle of the incident vector in the sample frame.
    SampleTheta,
    /// Sample rotation about its own normal: the azimuth of the incident vector.
    SamplePhi,
    /// Detector head polar angle from the lamp direction (lab +Z).
    DetTheta,
    /// Detector head azimuth about the lamp direction.
    DetPhi,
}

impl Axis {
    /// All axes in wire order (`st sp dt dp`).
    pub const ALL: [Axis; 4] = [
        Axis::SampleTheta,
        Axis::SamplePhi,
        Axis::DetTheta,
        Axis::DetPhi,
    ];

    /// The two-letter wire name.
    pub fn code(self) -> &'static str {
        match self {
            Axis::SampleTheta => "st",
            Axis::SamplePhi => "sp",
            Axis::DetTheta => "dt",
            Axis::DetPhi => "dp",
        }
    }

    /// Parses a wire name.
    pub fn from_code(s: &str) -> Option<Axis> {
        Axis::ALL.into_iter().find(|a| a.code() == s)
    }

    /// Index into [`Axis::ALL`].
    pub fn index(self) -> usize {
        match self {
            Axis::SampleTheta => 0,
            Axis::SamplePhi => 1,
            Axis::DetTheta => 2,
            Axis::DetPhi => 3,
        }
    }
}

/// The sample mount's two axes, degrees.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SamplePose {
    pub theta: f64,
    pub phi: f64,
}

/// The detector head's two axes, degrees, in the lab frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DetectorPos {
    /// Angle from the lamp direction (lab +Z). 0 is in front of the lamp (the head blocks the
    /// beam there); 180 is straight through the sample.
    pub theta: f64,
    /// Azimuth about lab +Z, counter-clockwise from lab +X.
    pub phi: f64,
}

/// Positions of all four axes, degrees.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AxisPositions {
    pub sample: SamplePose,
    pub detector: DetectorPos,
}

impl AxisPositions {
    /// The four values in [`Axis::ALL`] order.
    pub fn to_array(self) -> [f64; 4] {
        [
            self.sample.theta,
            self.sample.phi,
            self.detector.theta,
            self.detector.phi,
        ]
    }

    /// Inverse of [`Self::to_array`].
    pub fn from_array(a: [f64; 4]) -> AxisPositions {
        AxisPositions {
            sample: SamplePose {
                theta: a[0],
                phi: a[1],
            },
            detector: DetectorPos {
                theta: a[2],
                phi: a[3],
            },
        }
    }

    /// The incident vector (toward the lamp) in the sample's RADIANCE frame.
    pub fn incident(self) -> Dir {
        self.sample.incident()
    }

    /// The outgoing vector (toward the detector) in the sample's RADIANCE frame.
    pub fn outgoing(self) -> Dir {
        self.sample.to_sample(self.detector.lab_dir())
    }

    /// Axis positions that put the lamp along `incident` and the detector along `outgoing`
    /// (both in the sample frame). The sample axes take the incident vector's RADIANCE angles;
    /// the detector azimuth is in [0, 360).
    pub fn from_dirs(incident: Dir, outgoing: Dir) -> AxisPositions {
        let a = incident.angles();
        let sample = SamplePose {
            theta: a.theta,
            phi: a.phi,
        };
        let lab = sample.to_lab(outgoing).angles();
        AxisPositions {
            sample,
            detector: DetectorPos {
                theta: lab.theta,
                phi: lab.phi,
            },
        }
    }
}

impl SamplePose {
    /// The lab→sample rotation `Rz(phi) · Ry(theta)`.
    pub fn lab_to_sample(self) -> DMat3 {
        DMat3::from_rotation_z(self.phi.to_radians())
            * DMat3::from_rotation_y(self.theta.to_radians())
    }

    /// The incident vector in the sample frame: the image of lab +Z.
    pub fn incident(self) -> Dir {
        self.to_sample(Dir::FRONT_NORMAL)
    }

    /// A lab-frame direction seen in the sample frame.
    pub fn to_sample(self, lab: Dir) -> Dir {
        renorm(self.lab_to_sample() * lab.vec())
    }

    /// A sample-frame direction seen in the lab frame.
    pub fn to_lab(self, sample: Dir) -> Dir {
        renorm(self.lab_to_sample().transpose() * sample.vec())
    }
}

impl DetectorPos {
    /// The detector's direction from the sample, in the lab frame.
    pub fn lab_dir(self) -> Dir {
        Angles::new(self.theta, self.phi).dir()
    }

    /// Angle between the detector and the lamp as seen from the sample, degrees. The head
    /// shadows the beam when this is below its angular radius.
    pub fn angle_to_lamp(self) -> f64 {
        self.lab_dir().angle_to(Dir::FRONT_NORMAL).to_degrees()
    }
}

/// Rotations keep length; this only strips rounding so `Dir::from_unit`'s check holds.
fn renorm(v: DVec3) -> Dir {
    Dir::new(v).unwrap_or(Dir::FRONT_NORMAL)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn incident_has_the_sample_axes_as_angles() {
        for &(t, p) in &[
            (0.0, 0.0),
            (30.0, 0.0),
            (45.0, 90.0),
            (60.0, 210.0),
            (135.0, 30.0),
        ] {
            let pose = SamplePose { theta: t, phi: p };
            let a = pose.incident().angles();
            assert!((a.theta - t).abs() < 1e-9, "{t} {p}: {a}");
            if t > 0.0 {
                assert!((a.phi - p).abs() < 1e-9, "{t} {p}: {a}");
            }
        }
    }

    #[test]
    fn mirror_direction_is_twice_the_tilt_opposite_the_lamp() {
        // Detector at 2*theta from the lamp on the far side of the sample tilt.
        let pos = AxisPositions {
            sample: SamplePose {
                theta: 30.0,
                phi: 0.0,
            },
            detector: DetectorPos {
                theta: 60.0,
                phi: 180.0,
            },
        };
        let mirror = pos.incident().mirrored();
        assert!(pos.outgoing().angle_to(mirror) < 1e-9);
        // Straight through: the reversed incident vector.
        let through = AxisPositions {
            detector: DetectorPos {
                theta: 180.0,
                phi: 0.0,
            },
            ..pos
        };
        assert!(through.outgoing().angle_to(pos.incident().reversed()) < 1e-9);
    }

    #[test]
    fn from_dirs_inverts_the_transform() {
        for &(ti, pi, to, po) in &[
            (20.0, 10.0, 50.0, 200.0),
            (70.0, 300.0, 120.0, 45.0),
            (5.0, 0.0, 175.0, 90.0),
            (150.0, 45.0, 30.0, 10.0),
        ] {
            let i = Angles::new(ti, pi).dir();
            let o = Angles::new(to, po).dir();
            let pos = AxisPositions::from_dirs(i, o);
            assert!(pos.incident().angle_to(i) < 1e-9);
            assert!(pos.outgoing().angle_to(o) < 1e-9);
        }
    }
}
