//! Fault injection: seeded and deterministic, so a failing test replays exactly.
//!
//! Rates are per line (bytes) or per sample; counts ("the Nth MOVE") are since start-up. Every
//! decision is [`crate::rng`] of (seed, what, counter), never of timing.

use goniod::rng;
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
    /// A lamp excursion that goes out of tolerance and comes back (once).
    pub lamp_excursion: Option<LampExcursion>,
    /// The serial link goes dead for a while and comes back (once).
    pub link_outage: Option<LinkOutage>,
}

/// A link outage, as when a cable is pulled and plugged back: after `after_samples` sweep
/// samples since start-up, for `duration_s` device seconds, nothing the device sends arrives
/// and nothing sent to it is heard. The device itself carries on (a running sweep finishes,
/// its lines are lost). Triggered by a sample count and timed on the device clock, like
/// [`LampExcursion`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkOutage {
    pub after_samples: u64,
    pub duration_s: f64,
}

impl LinkOutage {
    /// Parses `AFTER_SAMPLES,DURATION_S` (the `--fault-link-outage` form).
    pub fn parse(s: &str) -> Result<LinkOutage, String> {
        let Some((after, dur)) = s.split_once(',') else {
            return Err(format!("expected AFTER_SAMPLES,DURATION_S, got {s:?}"));
        };
        let after_samples = after
            .trim()
            .parse::<u64>()
            .map_err(|e| format!("AFTER_SAMPLES {after:?}: {e}"))?;
        let duration_s = dur
            .trim()
            .parse::<f64>()
            .ok()
            .filter(|d| d.is_finite() && *d >= 0.0)
            .ok_or_else(|| format!("DURATION_S {dur:?} is not a number >= 0"))?;
        Ok(LinkOutage {
            after_samples,
            duration_s,
        })
    }
}

/// A lamp that wanders and recovers, as a warming or flickering lamp does: after
/// `after_samples` sweep samples since start-up the monitor ramps linearly by `amplitude`
/// (a fraction, signed) over `ramp_s` device seconds, stays there for `hold_s`, and ramps back
/// over `ramp_s`; then it is nominal again.
///
/// It is triggered by a sample count, so it lands at the same point of a scan however the
/// host paces it, and timed on the device clock, so it passes while the scan is suspended and
/// sweeps nothing. No randomness: a run with the same settings replays exactly.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LampExcursion {
    pub after_samples: u64,
    pub ramp_s: f64,
    pub hold_s: f64,
    pub amplitude: f64,
}

impl LampExcursion {
    /// Parses `AFTER_SAMPLES,RAMP_S,HOLD_S,AMPLITUDE` (the `--fault-lamp-excursion` form).
    pub fn parse(s: &str) -> Result<LampExcursion, String> {
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        let [after, ramp, hold, amp] = parts[..] else {
            return Err(format!(
                "expected AFTER_SAMPLES,RAMP_S,HOLD_S,AMPLITUDE, got {s:?}"
            ));
        };
        let after = after
            .parse::<u64>()
            .map_err(|e| format!("AFTER_SAMPLES {after:?}: {e}"))?;
        let num = |name: &str, v: &str| {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("{name} {v:?} is not a finite number"))
        };
        let e = LampExcursion {
            after_samples: after,
            ramp_s: num("RAMP_S", ramp)?,
            hold_s: num("HOLD_S", hold)?,
            amplitude: num("AMPLITUDE", amp)?,
        };
        if e.ramp_s < 0.0 || e.hold_s < 0.0 {
            return Err("RAMP_S and HOLD_S must be >= 0".into());
        }
        if e.amplitude <= -1.0 {
            return Err("AMPLITUDE must be > -1 (the lamp cannot go below dark)".into());
        }
        Ok(e)
    }

    /// Relative lamp change `dt` device seconds after the trigger.
    pub fn offset(&self, dt: f64) -> f64 {
        let r = self.ramp_s;
        let shape = if dt <= 0.0 {
            0.0
        } else if dt < r {
            dt / r
        } else if dt <= r + self.hold_s {
            1.0
        } else if dt < 2.0 * r + self.hold_s {
            (2.0 * r + self.hold_s - dt) / r
        } else {
            0.0
        };
        self.amplitude * shape
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn excursion_ramps_out_holds_and_returns() {
        let e = LampExcursion::parse("100, 10, 20, 0.05").unwrap();
        assert_eq!(e.after_samples, 100);
        assert_eq!(e.offset(-1.0), 0.0);
        assert!((e.offset(5.0) - 0.025).abs() < 1e-12);
        assert_eq!(e.offset(15.0), 0.05);
        assert!((e.offset(35.0) - 0.025).abs() < 1e-12);
        assert_eq!(e.offset(40.0), 0.0);
        assert_eq!(e.offset(1e9), 0.0);
        for bad in ["1,2,3", "x,1,1,0.1", "1,-1,1,0.1", "1,1,1,-1", "1,1,1,nan"] {
            assert!(LampExcursion::parse(bad).is_err(), "{bad}");
        }
        assert_eq!(
            LinkOutage::parse("10, 2.5").unwrap(),
            LinkOutage {
                after_samples: 10,
                duration_s: 2.5
            }
        );
        for bad in ["10", "x,1", "1,-1", "1,inf"] {
            assert!(LinkOutage::parse(bad).is_err(), "{bad}");
        }
    }
}
