//! Job workers (shell layer): the SQLite queue and the workers that run fits off the async
//! runtime.

pub mod queue;

pub use queue::{JobView, Outcome, Queue};
