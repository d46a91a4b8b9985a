//! api (shell layer).
