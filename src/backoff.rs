//! Exponential backoff between attempts at something that is away (the device, the database):
//! the one rule every retry loop of the shell follows.

use std::time::Duration;

/// Waits between attempts: `first`, then twice the last wait, at most `max`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Backoff {
    pub first: Duration,
    pub max: Duration,
}

impl Backoff {
    pub const fn new(first: Duration, max: Duration) -> Backoff {
        Backoff { first, max }
    }

    /// The wait after an attempt that followed a wait of `delay` failed too.
    pub fn after(&self, delay: Duration) -> Duration {
        (delay * 2).min(self.max)
    }
}

impl Default for Backoff {
    /// Reconnecting a device: from half a second up to 30 s.
    fn default() -> Self {
        Backoff::new(Duration::from_millis(500), Duration::from_secs(30))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn doubles_up_to_the_bound() {
        let b = Backoff::new(Duration::from_millis(250), Duration::from_secs(1));
        let mut d = b.first;
        let mut seen = vec![d];
        for _ in 0..4 {
            d = b.after(d);
            seen.push(d);
        }
        let ms: Vec<u128> = seen.iter().map(|d| d.as_millis()).collect();
        assert_eq!(ms, [250, 500, 1000, 1000, 1000]);
    }
}
