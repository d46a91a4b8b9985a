//! Klems angle bases (Full, Half, Quarter) and Klems matrices. TODO(issue 2).
