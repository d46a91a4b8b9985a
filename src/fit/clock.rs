//! Time as the shell hands it in. The core never reads the wall clock itself: a fit that
//! reports how long its stages took is given a [`Clock`] by its caller (the CLI and the jobs
//! pass `goniod::clock::WallClock`; tests and untimed callers pass [`NoClock`], and the
//! timings then read 0).

/// A monotonic source of seconds.
pub trait Clock: Sync {
    /// Seconds since an origin fixed for this clock.
    fn seconds(&self) -> f64;
}

/// A clock that stands still: every duration it measures is 0.
pub struct NoClock;

impl Clock for NoClock {
    fn seconds(&self) -> f64 {
        0.0
    }
}

/// Runs `f`; returns its result and the seconds it took by `clock`.
pub fn timed<T>(clock: &dyn Clock, f: impl FnOnce() -> T) -> (T, f64) {
    let t0 = clock.seconds();
    let out = f();
    (out, clock.seconds() - t0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU64, Ordering};

    /// A clock that advances one second per reading.
    struct Ticks(AtomicU64);

    impl Clock for Ticks {
        fn seconds(&self) -> f64 {
            self.0.fetch_add(1, Ordering::Relaxed) as f64
        }
    }

    #[test]
    fn timed_is_the_difference_of_two_readings() {
        let c = Ticks(AtomicU64::new(10));
        let (v, s) = timed(&c, || 7);
        assert_eq!((v, s), (7, 1.0));
        assert_eq!(timed(&NoClock, || ()).1, 0.0);
    }
}
