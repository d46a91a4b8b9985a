//! Deterministic randomness and content hashing, the one home of both for goniod, the
//! simulator and the tests.
//!
//! Everything here is a pure function of its inputs, so a synthetic scan, a held-out split, a
//! simulated sample or a benchmark's bootstrap is the same for the same seed on every machine
//! and at every thread count.
//!
//! * [`splitmix64`] is SplitMix64's step (add the golden-ratio increment, then mix): used
//!   directly it is a good 64-bit hash of a counter, so a number drawn for sample `k` does not
//!   depend on how many numbers were drawn before it.
//! * [`SplitMix64`] is the same generator as a sequential stream, for code that draws in order.
//! * [`hash`], [`uniform`] and [`normal`] turn a tuple of words (seed, plan, segment, index,
//!   stream, ...) into one number; the simulator keys every sample's noise this way so a
//!   resumed scan reproduces exactly.
//! * [`fnv1a`] is FNV-1a (64 bit) over bytes: a stable key of a text (a plan, a configuration,
//!   a file) that does not change between builds or platforms.

use std::f64::consts::TAU;

/// SplitMix64's golden-ratio increment (2^64 / phi).
pub const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// One step of SplitMix64 from state `z`: adds [`GOLDEN`], then applies the output mix.
pub const fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(GOLDEN);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The top 53 bits of `h` as a number in [0, 1).
pub fn unit(h: u64) -> f64 {
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// The top 53 bits of `h` as a number in (0, 1): offset by half a step, so never 0 or 1 (safe
/// under a logarithm).
pub fn unit_open(h: u64) -> f64 {
    ((h >> 11) as f64 + 0.5) / (1u64 << 53) as f64
}

/// A standard normal number from two uniforms (Box-Muller); `u1` must be in (0, 1].
pub fn box_muller(u1: f64, u2: f64) -> f64 {
    (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
}

/// SplitMix64 as a sequential stream: the state is public so a stream is written
/// `SplitMix64(seed)`.
#[derive(Clone, Debug)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let z = splitmix64(self.0);
        self.0 = self.0.wrapping_add(GOLDEN);
        z
    }

    /// A uniform number in [0, 1).
    pub fn unit(&mut self) -> f64 {
        unit(self.next_u64())
    }

    /// A standard normal number (Box-Muller on two draws; the first is kept away from 0).
    pub fn normal(&mut self) -> f64 {
        let u = self.unit().max(1e-300);
        let v = self.unit();
        box_muller(u, v)
    }

    /// An index in 0..n (0 when `n` is 0).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next_u64() % n as u64) as usize
        }
    }
}

/// Hashes a tuple of words into one.
pub fn hash(words: &[u64]) -> u64 {
    let mut h = 0x243F_6A88_85A3_08D3u64;
    for &w in words {
        h = splitmix64(h ^ w);
    }
    h
}

/// A uniform number in (0, 1) from a tuple of words.
pub fn uniform(words: &[u64]) -> f64 {
    unit_open(hash(words))
}

/// A standard normal number from a tuple of words (Box-Muller on the tuple extended by 1 and
/// by 2).
pub fn normal(words: &[u64]) -> f64 {
    let mut k = words.to_vec();
    k.push(1);
    let u1 = uniform(&k);
    if let Some(last) = k.last_mut() {
        *last = 2;
    }
    let u2 = uniform(&k);
    box_muller(u1, u2)
}

/// FNV-1a, 64 bit, over `bytes`.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stream_and_step_agree() {
        let mut s = SplitMix64(42);
        let a = s.next_u64();
        let b = s.next_u64();
        assert_eq!(a, splitmix64(42));
        assert_eq!(b, splitmix64(42u64.wrapping_add(GOLDEN)));
        // The published first output of SplitMix64 seeded with 0.
        assert_eq!(SplitMix64(0).next_u64(), 0xE220_A839_7B1D_CDAF);
    }

    #[test]
    fn normals_have_unit_moments_and_are_pure() {
        let n = 20_000u64;
        let xs: Vec<f64> = (0..n).map(|i| normal(&[7, 1, 2, i])).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
        assert_eq!(normal(&[7, 1, 2, 5]), xs[5]);
    }

    #[test]
    fn fnv1a_matches_the_reference_values() {
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(b"foobar"), 0x8594_4171_f739_67e8);
    }
}
