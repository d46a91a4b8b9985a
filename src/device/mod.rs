//! device (shell layer).
