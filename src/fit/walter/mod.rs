//! Walter et al. 2007 fit (issue 6).
