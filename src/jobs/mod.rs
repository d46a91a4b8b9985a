//! Job workers (shell layer): the SQLite queue and the workers that run fits off the async
//! runtime.

pub mod data;
pub mod fits;
pub mod queue;

pub use queue::{JobOutcome, JobView, Queue};
pub mod worker;

pub use worker::{spawn_workers, JobError, JobInput, JobRunner, Loader, WorkerConfig, Workers};
