//! RADIANCE tensor trees (rank 3 and 4). TODO(issue 2).
