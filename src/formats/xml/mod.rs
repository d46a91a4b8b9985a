//! LBNL XML BSDF files.
