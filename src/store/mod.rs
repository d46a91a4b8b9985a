//! store (shell layer).
