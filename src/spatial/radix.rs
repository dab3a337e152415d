//! Stable LSD radix sort on integer keys: the index build and the voxel sets sort hundreds of
//! thousands of small keys per scan, where this is several times faster than a comparison sort.

/// Bits per pass: 4096 counters fit in L1.
const DIGIT_BITS: u32 = 12;
const BUCKETS: usize = 1 << DIGIT_BITS;

/// Sorts `items` stably by `key(item)`, which must be below `2^key_bits`. Passes in which every
/// key has the same digit are skipped.
pub(crate) fn sort_by_key<T: Copy + Default>(
    items: &mut Vec<T>,
    key_bits: u32,
    key: impl Fn(&T) -> u64,
) {
    if items.len() < 2 {
        return;
    }
    let mut scratch = vec![T::default(); items.len()];
    let mut counts = vec![0usize; BUCKETS];
    for pass in 0..key_bits.div_ceil(DIGIT_BITS) {
        let shift = pass * DIGIT_BITS;
        counts.iter_mut().for_each(|c| *c = 0);
        for item in items.iter() {
            counts[((key(item) >> shift) as usize) & (BUCKETS - 1)] += 1;
        }
        if counts.contains(&items.len()) {
            continue;
        }
        let mut offset = 0;
        for c in counts.iter_mut() {
            let here = *c;
            *c = offset;
            offset += here;
        }
        for item in items.iter() {
            let bucket = ((key(item) >> shift) as usize) & (BUCKETS - 1);
            scratch[counts[bucket]] = *item;
            counts[bucket] += 1;
        }
        std::mem::swap(items, &mut scratch);
    }
}

/// Sorts plain keys below `2^key_bits` and removes duplicates.
pub(crate) fn sort_unique(keys: &mut Vec<u64>, key_bits: u32) {
    sort_by_key(keys, key_bits, |&k| k);
    keys.dedup();
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn sorts_stably_like_the_standard_library() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut items: Vec<(u64, u32)> = (0..5000)
            .map(|i| (rng.random_range(0..1u64 << 48) & !0xff, i))
            .collect();
        items.extend((0..100).map(|i| (42u64, 5000 + i)));
        let mut want = items.clone();
        want.sort_by_key(|&(k, _)| k);
        sort_by_key(&mut items, 48, |&(k, _)| k);
        assert_eq!(items, want);
    }

    #[test]
    fn sort_unique_dedups() {
        let mut keys = vec![5u64, 3, 5, 1 << 30, 0, 3];
        sort_unique(&mut keys, 31);
        assert_eq!(keys, vec![0, 3, 5, 1 << 30]);
    }
}
