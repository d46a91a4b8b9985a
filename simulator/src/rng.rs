//! Counter-based randomness: every random number is a pure function of a key tuple.
//!
//! A sample's noise must not depend on how many numbers were drawn before it (an RNG stream
//! position), on timing, or on autorange history, so a resumed scan reproduces exactly. Hashing
//! the tuple (seed, plan, segment, index, stream) with splitmix64 gives that.

/// One round of splitmix64's output function.
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Hashes a tuple of words into one.
pub fn hash(words: &[u64]) -> u64 {
    let mut h = 0x243F_6A88_85A3_08D3u64;
    for &w in words {
        h = splitmix64(h ^ w);
    }
    h
}

/// A uniform number in (0, 1) from a tuple.
pub fn uniform(words: &[u64]) -> f64 {
    // 53 random bits, offset by half a step so the result is never 0 or 1.
    ((hash(words) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
}

/// A standard normal number from a tuple (Box-Muller on two derived uniforms).
pub fn normal(words: &[u64]) -> f64 {
    let mut k = words.to_vec();
    k.push(1);
    let u1 = uniform(&k);
    if let Some(last) = k.last_mut() {
        *last = 2;
    }
    let u2 = uniform(&k);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
