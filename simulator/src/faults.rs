//! Fault injection: seeded and deterministic, so a failing test replays exactly.
//!
//! Rates are per line (bytes) or per sample; counts ("the Nth MOVE") are since start-up. Every
//! decision is [`crate::rng`] of (seed, what, counter), never of timing.

use crate::rng;
use serde::{Deserialize, Serialize};

/// Which faults to inject (`[faults]` in the config file, or `--fault-*` flags).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FaultConfig {
    /// Probability that an output line loses one byte.
    pub drop_byte_rate: f64,
    /// Probability that an output line has one byte replaced.
    pub garble_byte_rate: f64,
    /// Probability that a reply is delayed by `delay_ms`.
    pub delay_rate: f64,
    pub delay_ms: u64,
    /// The Nth MOVE (1-based) stalls on the detector theta axis.
    pub stall_move: Option<u64>,
    /// The Nth MOVE (1-based) trips the detector theta limit switch.
    pub limit_move: Option<u64>,
    /// Probability that a sweep sample is hit by a light spike and saturates.
    pub overrange_rate: f64,
    /// The Nth READ (1-based) reports over-range.
    pub overrange_read: Option<u64>,
    /// Lamp output change per hour of device time, as a fraction (0.05 = +5 %/h).
    pub lamp_drift_per_hour: f64,
    /// The device resets after this many sweep samples since start-up (once).
    pub reset_after_samples: Option<u64>,
}

/// What happens to one output line.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LineFault {
    None,
    DropByte(usize),
    GarbleByte(usize),
}

impl FaultConfig {
    /// Whether line number `n` is damaged, and how (the terminator is never touched, so the
    /// damage stays within one line, as a noisy serial line mostly does).
    pub fn line_fault(&self, seed: u64, n: u64, len: usize) -> LineFault {
        if len < 2 {
            return LineFault::None;
        }
        let pos = (rng::hash(&[seed, 0xB17E, n]) % (len as u64 - 1)) as usize;
        if self.drop_byte_rate > 0.0 && rng::uniform(&[seed, 0xD409, n]) < self.drop_byte_rate {
            LineFault::DropByte(pos)
        } else if self.garble_byte_rate > 0.0
            && rng::uniform(&[seed, 0x6A4B, n]) < self.garble_byte_rate
        {
            LineFault::GarbleByte(pos)
        } else {
            LineFault::None
        }
    }

    /// Whether reply number `n` is delayed.
    pub fn delays(&self, seed: u64, n: u64) -> bool {
        self.delay_rate > 0.0 && rng::uniform(&[seed, 0xDE1A, n]) < self.delay_rate
    }

    /// Whether a sweep sample is hit by an over-range spike.
    pub fn spikes(&self, seed: u64, key: &[u64]) -> bool {
        if self.overrange_rate <= 0.0 {
            return false;
        }
        let mut k = vec![seed, 0x5B1C];
        k.extend_from_slice(key);
        rng::uniform(&k) < self.overrange_rate
    }
}

/// Applies a line fault to an encoded line.
pub fn damage(line: &mut Vec<u8>, f: LineFault) {
    match f {
        LineFault::None => {}
        LineFault::DropByte(p) if p < line.len() => {
            line.remove(p);
        }
        LineFault::GarbleByte(p) if p < line.len() => {
            // Stay printable so the damage is a wrong character, not a line break.
            line[p] = if line[p] == b'#' { b'%' } else { b'#' };
        }
        _ => {}
    }
}
