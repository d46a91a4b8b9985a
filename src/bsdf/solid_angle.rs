//! Per-sample solid-angle weights for irregular sampling on the sphere. TODO(issue 2).
