//! Geometry and conventions, exactly as RADIANCE uses them (REFERENCE §2).
//!
//! * Right-handed frame; +Z is the surface normal on the **front** side, +Y is up, +X is right
//!   seen from the front.
//! * Every direction points **away** from the surface: the incident vector points toward the
//!   source, the outgoing vector toward the detector.
//! * theta is measured from +Z in degrees (theta > 90 is the back side); phi is counter-clockwise
//!   from +X seen from the front, in degrees.
//! * In goniod's own files and APIs, [`Side::Front`] means the vector has z > 0 (the source is on
//!   the +Z side). WINDOW's XML names are the reverse and appear only through
//!   [`Component::xml_direction`].
//!
//! Every other module uses these types; loose `(f64, f64)` angle pairs are not part of any API.

use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::fmt;

/// A unit direction vector pointing away from the surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dir(DVec3);

impl Dir {
    /// The front normal, +Z.
    pub const FRONT_NORMAL: Dir = Dir(DVec3::Z);
    /// The back normal, −Z.
    pub const BACK_NORMAL: Dir = Dir(DVec3::NEG_Z);

    /// Normalises `v`; `None` for a zero, infinite or NaN vector.
    pub fn new(v: DVec3) -> Option<Dir> {
        let len = v.length();
        if len.is_finite() && len > 0.0 {
            Some(Dir(v / len))
        } else {
            None
        }
    }

    /// Builds from components, normalising. `None` if the vector has no direction.
    pub fn from_xyz(x: f64, y: f64, z: f64) -> Option<Dir> {
        Dir::new(DVec3::new(x, y, z))
    }

    /// Wraps a vector the caller knows to be unit length (checked in debug builds).
    pub fn from_unit(v: DVec3) -> Dir {
        debug_assert!((v.length() - 1.0).abs() < 1e-9, "not a unit vector: {v:?}");
        Dir(v)
    }

    /// The vector from spherical angles.
    pub fn from_angles(a: Angles) -> Dir {
        let (st, ct) = a.theta.to_radians().sin_cos();
        let (sp, cp) = a.phi.to_radians().sin_cos();
        Dir(DVec3::new(st * cp, st * sp, ct))
    }

    /// Spherical angles of this vector: theta in [0, 180], phi in [0, 360).
    pub fn angles(self) -> Angles {
        let v = self.0;
        let theta = v.z.clamp(-1.0, 1.0).acos().to_degrees();
        let mut phi = v.y.atan2(v.x).to_degrees();
        if phi < 0.0 {
            phi += 360.0;
        }
        if phi >= 360.0 {
            phi -= 360.0;
        }
        Angles { theta, phi }
    }

    /// The underlying unit vector.
    pub fn vec(self) -> DVec3 {
        self.0
    }
    pub fn x(self) -> f64 {
        self.0.x
    }
    pub fn y(self) -> f64 {
        self.0.y
    }
    pub fn z(self) -> f64 {
        self.0.z
    }

    /// The side of the surface this vector points into (z = 0 counts as front).
    pub fn side(self) -> Side {
        if self.0.z >= 0.0 {
            Side::Front
        } else {
            Side::Back
        }
    }

    /// The opposite direction.
    pub fn reversed(self) -> Dir {
        Dir(-self.0)
    }

    /// The mirror direction about the surface normal (reflection).
    pub fn mirrored(self) -> Dir {
        Dir(DVec3::new(-self.0.x, -self.0.y, self.0.z))
    }

    /// The same vector on the other side of the surface (z negated).
    pub fn flipped_z(self) -> Dir {
        Dir(DVec3::new(self.0.x, self.0.y, -self.0.z))
    }

    /// Angle to another direction, in radians.
    pub fn angle_to(self, other: Dir) -> f64 {
        // atan2 of |a×b| and a·b is accurate for small and large angles alike.
        self.0.cross(other.0).length().atan2(self.0.dot(other.0))
    }

    /// Rotates about +Z by `rad` radians (counter-clockwise seen from the front).
    pub fn rotated_z(self, rad: f64) -> Dir {
        let (s, c) = rad.sin_cos();
        Dir(DVec3::new(
            c * self.0.x - s * self.0.y,
            s * self.0.x + c * self.0.y,
            self.0.z,
        ))
    }
}

/// Spherical angles in **degrees**, RADIANCE convention (theta from +Z, phi CCW from +X).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Angles {
    /// Polar angle from +Z, degrees; above 90 is the back side.
    pub theta: f64,
    /// Azimuth counter-clockwise from +X seen from the front, degrees.
    pub phi: f64,
}

impl Angles {
    pub fn new(theta: f64, phi: f64) -> Angles {
        Angles { theta, phi }
    }
    /// The direction these angles name.
    pub fn dir(self) -> Dir {
        Dir::from_angles(self)
    }
    /// True when both angles are finite.
    pub fn is_finite(self) -> bool {
        self.theta.is_finite() && self.phi.is_finite()
    }
}

impl fmt::Display for Angles {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // Three decimals (a milli-degree) is below any instrument's resolution; trailing zeros
        // and float noise such as 149.99999999999997 are dropped.
        fn short(x: f64) -> String {
            let s = format!("{x:.3}");
            let s = s.trim_end_matches('0').trim_end_matches('.');
            if s == "-0" {
                "0".to_string()
            } else {
                s.to_string()
            }
        }
        write!(f, "(theta {}, phi {})", short(self.theta), short(self.phi))
    }
}

/// A side of the sample. `Front` is the +Z side.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// z > 0: the +Z half space.
    Front,
    /// z < 0: the −Z half space.
    Back,
}

impl Side {
    pub fn other(self) -> Side {
        match self {
            Side::Front => Side::Back,
            Side::Back => Side::Front,
        }
    }
    /// +1 for front, −1 for back.
    pub fn sign(self) -> f64 {
        match self {
            Side::Front => 1.0,
            Side::Back => -1.0,
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            Side::Front => "front",
            Side::Back => "back",
        }
    }
}

/// Whether light leaves on the source's side (reflection) or passes through (transmission).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Hemisphere {
    Reflection,
    Transmission,
}

impl Hemisphere {
    /// The hemisphere an (incident, outgoing) pair falls into.
    pub fn of(incident: Dir, outgoing: Dir) -> Hemisphere {
        if incident.side() == outgoing.side() {
            Hemisphere::Reflection
        } else {
            Hemisphere::Transmission
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            Hemisphere::Reflection => "reflection",
            Hemisphere::Transmission => "transmission",
        }
    }
}

/// One of the four BSDF components: where the source is and where the light goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Component {
    /// The side the source (incident vector) is on.
    pub source: Side,
    /// Reflection or transmission.
    pub kind: Hemisphere,
}

impl Component {
    /// All four, in the order front R, front T, back R, back T.
    pub const ALL: [Component; 4] = [
        Component::new(Side::Front, Hemisphere::Reflection),
        Component::new(Side::Front, Hemisphere::Transmission),
        Component::new(Side::Back, Hemisphere::Reflection),
        Component::new(Side::Back, Hemisphere::Transmission),
    ];

    pub const fn new(source: Side, kind: Hemisphere) -> Component {
        Component { source, kind }
    }

    /// The component an (incident, outgoing) pair belongs to.
    pub fn of(incident: Dir, outgoing: Dir) -> Component {
        Component::new(incident.side(), Hemisphere::of(incident, outgoing))
    }

    /// The side the detector (outgoing vector) is on.
    pub fn detector(self) -> Side {
        match self.kind {
            Hemisphere::Reflection => self.source,
            Hemisphere::Transmission => self.source.other(),
        }
    }

    /// WINDOW's `WavelengthDataDirection` text for this component. WINDOW's front/back are
    /// the reverse of goniod's: a source on +Z is WINDOW's "Back".
    pub fn xml_direction(self) -> &'static str {
        match (self.source, self.kind) {
            (Side::Back, Hemisphere::Reflection) => "Reflection Front",
            (Side::Back, Hemisphere::Transmission) => "Transmission Front",
            (Side::Front, Hemisphere::Transmission) => "Transmission Back",
            (Side::Front, Hemisphere::Reflection) => "Reflection Back",
        }
    }

    /// Parses a `WavelengthDataDirection` text (surrounding whitespace ignored).
    pub fn from_xml_direction(s: &str) -> Option<Component> {
        Component::ALL
            .into_iter()
            .find(|c| c.xml_direction().eq_ignore_ascii_case(s.trim()))
    }

    /// RADIANCE's library slot name (`rf`, `rb`, `tf`, `tb`).
    pub fn radiance_slot(self) -> &'static str {
        match (self.source, self.kind) {
            (Side::Back, Hemisphere::Reflection) => "rb",
            (Side::Back, Hemisphere::Transmission) => "tb",
            (Side::Front, Hemisphere::Transmission) => "tf",
            (Side::Front, Hemisphere::Reflection) => "rf",
        }
    }

    /// goniod's own name, e.g. `front-transmission`.
    pub fn name(self) -> String {
        format!("{}-{}", self.source.as_str(), self.kind.as_str())
    }

    /// Parses goniod's own name, e.g. `back-reflection`.
    pub fn from_name(s: &str) -> Option<Component> {
        Component::ALL.into_iter().find(|c| c.name() == s.trim())
    }
}

impl fmt::Display for Component {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_round_trip() {
        for &(t, p) in &[
            (0.0, 0.0),
            (30.0, 45.0),
            (89.0, 359.0),
            (120.0, 200.0),
            (179.0, 10.0),
        ] {
            let a = Angles::new(t, p).dir().angles();
            assert!((a.theta - t).abs() < 1e-9, "{t} {p} -> {a}");
            if t > 0.0 && t < 180.0 {
                assert!((a.phi - p).abs() < 1e-9, "{t} {p} -> {a}");
            }
        }
    }

    #[test]
    fn component_table_matches_reference() {
        // REFERENCE §2: source -Z, detector -Z is "Reflection Front", slot rb.
        let src_back = Angles::new(150.0, 0.0).dir();
        let det_back = Angles::new(120.0, 40.0).dir();
        let det_front = Angles::new(20.0, 40.0).dir();
        let c = Component::of(src_back, det_back);
        assert_eq!(
            (c.xml_direction(), c.radiance_slot()),
            ("Reflection Front", "rb")
        );
        let c = Component::of(src_back, det_front);
        assert_eq!(
            (c.xml_direction(), c.radiance_slot()),
            ("Transmission Front", "tb")
        );
        let src_front = Angles::new(10.0, 0.0).dir();
        let c = Component::of(src_front, det_back);
        assert_eq!(
            (c.xml_direction(), c.radiance_slot()),
            ("Transmission Back", "tf")
        );
        let c = Component::of(src_front, det_front);
        assert_eq!(
            (c.xml_direction(), c.radiance_slot()),
            ("Reflection Back", "rf")
        );
        for c in Component::ALL {
            assert_eq!(Component::from_xml_direction(c.xml_direction()), Some(c));
            assert_eq!(Component::from_name(&c.name()), Some(c));
            assert_eq!(c.detector() == c.source, c.kind == Hemisphere::Reflection);
        }
    }

    #[test]
    fn bad_vectors_are_rejected() {
        assert!(Dir::from_xyz(0.0, 0.0, 0.0).is_none());
        assert!(Dir::from_xyz(f64::NAN, 0.0, 1.0).is_none());
    }
}
