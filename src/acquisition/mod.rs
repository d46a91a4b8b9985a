//! acquisition (shell layer).
