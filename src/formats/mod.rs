//! Text formats goniod reads and writes (core layer, pure).
//!
//! * [`pabopto`]: pgII "Mountain" measurement exports, RADIANCE `pabopto2bsdf` input.
//! * [`xml`]: LBNL/WINDOW XML BSDF files (Klems matrices and tensor trees).
//! * [`model`]: loading any model (XML or Walter JSON) behind the `Bsdf` interface.
//! * [`material`]: material descriptions (simulator presets), the truth behind simulated scans.

pub mod material;
pub mod model;
pub mod pabopto;
pub mod xml;
