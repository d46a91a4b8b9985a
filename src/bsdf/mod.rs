//! BSDF representations behind one query interface (core layer, pure).
//!
//! Like RADIANCE's libBSDF, callers see one interface, [`Bsdf`]: evaluate a pair of directions
//! and integrate a hemisphere. Whether the data is the Walter model, a Klems matrix, a tensor
//! tree or a lobe interpolant hides behind it. Fits produce it, writers serialise it, the
//! simulator measures it and `score` compares two of them.

pub mod geom;
pub mod health;
pub mod klems;
pub mod measured;
pub mod redirecting;
pub mod shirley_chiu;
pub mod solid_angle;
pub mod ttree;
pub mod walter;

pub use geom::{Angles, Component, Dir, Hemisphere, Side};

/// One query interface over every BSDF representation.
///
/// Values are photometric (CIE Y) BSDFs in 1/sr; directions follow [`geom`]'s conventions.
pub trait Bsdf: Send + Sync {
    /// The BSDF for light arriving from `incident` and leaving toward `outgoing`.
    fn eval(&self, incident: Dir, outgoing: Dir) -> f64;

    /// The components this model holds data for.
    fn components(&self) -> Vec<Component>;

    /// A one-line description ("Klems Full matrix", ...).
    fn describe(&self) -> String;

    /// Hemispherical reflectance or transmittance for `incident`: the integral of
    /// `f * |cos theta_out|` over the outgoing hemisphere `kind`.
    ///
    /// The default integrates on a Shirley-Chiu grid (equal projected solid angle per cell)
    /// with 4 jittered-free stratified samples per cell; representations with piecewise
    /// constant data override it with an exact sum.
    fn hemispherical(&self, incident: Dir, kind: Hemisphere) -> f64 {
        shirley_chiu::integrate_hemisphere(incident, kind, 128, |o| self.eval(incident, o))
    }
}

impl<T: Bsdf + ?Sized> Bsdf for Box<T> {
    fn eval(&self, incident: Dir, outgoing: Dir) -> f64 {
        (**self).eval(incident, outgoing)
    }
    fn components(&self) -> Vec<Component> {
        (**self).components()
    }
    fn describe(&self) -> String {
        (**self).describe()
    }
    fn hemispherical(&self, incident: Dir, kind: Hemisphere) -> f64 {
        (**self).hemispherical(incident, kind)
    }
}
