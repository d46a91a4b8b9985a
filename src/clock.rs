//! The wall clock the shell hands to the core's timed fits (`fit::clock::Clock`).

use crate::fit::clock::Clock;
use std::time::Instant;

/// Monotonic wall-clock seconds since the clock was made.
pub struct WallClock(Instant);

impl WallClock {
    pub fn new() -> WallClock {
        WallClock(Instant::now())
    }
}

impl Default for WallClock {
    fn default() -> Self {
        WallClock::new()
    }
}

impl Clock for WallClock {
    fn seconds(&self) -> f64 {
        self.0.elapsed().as_secs_f64()
    }
}
