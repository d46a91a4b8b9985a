//! Sorting the core's hot paths need beyond the standard library's (core layer, pure).

/// Sorts `(key, index)` pairs built in index order by key, then index: a stable least
/// significant digit radix sort on the key, three passes of 11 bits (no comparisons; a few
/// times faster than a comparison sort at pgII set sizes).
pub fn radix_sort(keys: &mut Vec<(u32, u32)>) {
    if keys.len() < 256 {
        keys.sort_unstable();
        return;
    }
    let mut other = vec![(0u32, 0u32); keys.len()];
    for shift in [0u32, 11, 22] {
        let digit = |k: u32| ((k >> shift) & 0x7FF) as usize;
        let mut count = vec![0usize; 2049];
        for &(k, _) in keys.iter() {
            count[digit(k) + 1] += 1;
        }
        for d in 1..count.len() {
            count[d] += count[d - 1];
        }
        for &e in keys.iter() {
            let slot = &mut count[digit(e.0)];
            other[*slot] = e;
            *slot += 1;
        }
        std::mem::swap(keys, &mut other);
    }
}

#[cfg(test)]
mod tests {
    use super::radix_sort;
    use crate::rng::SplitMix64;

    #[test]
    fn radix_sort_orders_by_key_then_index() {
        let mut rng = SplitMix64(21);
        for n in [0, 1, 255, 256, 5000] {
            // Few distinct keys, so many ties; some keys use all 32 bits.
            let keys: Vec<(u32, u32)> = (0..n)
                .map(|k| {
                    let r = rng.next_u64();
                    let key = if r & 1 == 0 {
                        ((r >> 8) % 40) as u32
                    } else {
                        (r >> 32) as u32
                    };
                    (key, k as u32)
                })
                .collect();
            let mut want = keys.clone();
            want.sort_unstable();
            let mut got = keys;
            radix_sort(&mut got);
            assert_eq!(got, want, "n = {n}");
        }
    }
}
