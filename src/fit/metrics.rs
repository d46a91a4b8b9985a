//! Truth metrics shared by the fitting routes (issue 6).
