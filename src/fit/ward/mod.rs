//! Ward et al. data-driven route (issue 7).
