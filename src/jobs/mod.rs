//! jobs (shell layer).
