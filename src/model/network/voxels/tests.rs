use super::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_voxels(n: usize, extent: i32, seed: u64) -> VoxelSet {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let keys: Vec<VoxelKey> = (0..n)
        .map(|_| {
            [
                rng.random_range(-extent..extent),
                rng.random_range(-extent..extent),
                rng.random_range(-extent..extent),
            ]
        })
        .collect();
    VoxelSet::from_keys(keys).0
}

#[test]
fn submanifold_table_matches_brute_force_neighbour_search() {
    let voxels = random_voxels(400, 6, 1);
    let table = submanifold_table(&voxels);
    let offsets = kernel_offsets();
    let n = voxels.len();
    let mut expected = vec![n as u32; n * 27];
    for (j, kj) in voxels.keys.iter().enumerate() {
        for (i, ki) in voxels.keys.iter().enumerate() {
            let d = [ki[0] - kj[0], ki[1] - kj[1], ki[2] - kj[2]];
            if let Some(k) = offsets.iter().position(|o| *o == d) {
                expected[j * 27 + k] = i as u32;
            }
        }
    }
    assert_eq!(table, expected);
    // Some voxels have neighbours besides themselves, some taps are missing.
    assert!(KernelMap::taps(&table, n) > n);
    assert!(KernelMap::taps(&table, n) < n * 27);
}

#[test]
fn submanifold_table_over_many_merge_chunks_matches_a_hash_lookup() {
    // Several chunks, each starting its cursors mid-level, and negative keys; then the same
    // with keys too far out to pack, which merge on the keys themselves.
    let mut voxels = random_voxels(5 * MERGE_CHUNK, 14, 4);
    assert!(voxels.len() > 3 * MERGE_CHUNK, "{} voxels", voxels.len());
    assert!(voxels.keys.iter().all(|k| packed_key(k).is_some()));
    for far in [None, Some([1 << 21, 0, 0]), Some([3, -(1 << 20), 1 << 25])] {
        if let Some(key) = far {
            voxels.keys.push(key);
            voxels.keys.push([key[0], key[1], key[2] + 1]);
            assert!(packed_key(&key).is_none());
        }
        let n = voxels.len();
        let lookup: HashMap<VoxelKey, usize> = voxels
            .keys
            .iter()
            .enumerate()
            .map(|(i, &k)| (k, i))
            .collect();
        let mut expected = vec![n as u32; n * 27];
        for (j, key) in voxels.keys.iter().enumerate() {
            for (k, o) in kernel_offsets().iter().enumerate() {
                let at = [key[0] + o[0], key[1] + o[1], key[2] + o[2]];
                if let Some(&i) = lookup.get(&at) {
                    expected[j * 27 + k] = i as u32;
                }
            }
        }
        assert_eq!(submanifold_table(&voxels), expected, "far key {far:?}");
    }
}

#[test]
fn packed_keys_order_like_keys() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let limit = (1 << 20) - 2;
    let mut keys: Vec<VoxelKey> = (0..2000)
        .map(|_| [0; 3].map(|_| rng.random_range(-3..3) * (limit / 3) + rng.random_range(-2..2)))
        .collect();
    keys.extend([[limit; 3], [-limit; 3], [0, -limit, limit]]);
    for a in &keys {
        for b in keys.iter().take(200) {
            assert_eq!(packed_key(a).cmp(&packed_key(b)), a.cmp(b), "{a:?} {b:?}");
        }
    }
    assert!(packed_key(&[limit + 1, 0, 0]).is_none() && packed_key(&[0, 0, -(1 << 20)]).is_none());
    assert!(packed_key(&[0, 0, -(1 << 20) + 1]).is_some());
}

#[test]
fn spatial_voxel_set_holds_the_same_voxels_in_morton_order() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    // Negative and positive keys, repeats, and a few far outside the 16 Morton bits.
    let mut keys: Vec<VoxelKey> = (0..3000)
        .map(|_| {
            [
                rng.random_range(-40..40),
                rng.random_range(-40..40),
                rng.random_range(-5..5),
            ]
        })
        .collect();
    keys.extend([[1 << 20, 0, 0], [-(1 << 20), 3, 3], [1 << 20, 0, 0]]);
    let (spatial, members) = VoxelSet::from_keys_spatial(&keys);
    let (plain, _) = VoxelSet::from_keys(keys.iter().copied());
    for (key, &m) in keys.iter().zip(&members) {
        assert_eq!(spatial.keys[m], *key);
    }
    let mut a = spatial.keys.clone();
    let mut b = plain.keys.clone();
    a.sort_unstable();
    b.sort_unstable();
    assert_eq!(a, b, "the same voxels, each once");
    let code = |k: &VoxelKey| {
        let u = |v: i32| (v as u32).wrapping_add(1 << 15);
        crate::spatial::morton::morton_code(u(k[0]), u(k[1]), u(k[2]))
    };
    assert!(spatial.keys.windows(2).all(|w| code(&w[0]) <= code(&w[1])));
}

#[test]
fn downsample_table_puts_children_under_floor_halved_parents() {
    let voxels = random_voxels(300, 5, 2);
    let (coarse, parent_of, slots) = voxels.coarsen();
    let table = downsample_table(&parent_of, &slots, coarse.len());
    let mut seen = vec![false; voxels.len()];
    for (entry, &fine) in table.iter().enumerate() {
        let fine = fine as usize;
        if fine == voxels.len() {
            continue;
        }
        let (parent, slot) = (entry / 8, entry % 8);
        let k = voxels.keys[fine];
        let c = coarse.keys[parent];
        let child = [k[0] - 2 * c[0], k[1] - 2 * c[1], k[2] - 2 * c[2]];
        assert!(child.iter().all(|v| (0..2).contains(v)));
        assert_eq!((child[0] * 4 + child[1] * 2 + child[2]) as usize, slot);
        assert!(!seen[fine]);
        seen[fine] = true;
    }
    assert!(seen.iter().all(|&s| s));
}

#[test]
fn coarsening_a_morton_level_by_runs_numbers_parents_as_the_hash_does() {
    // Clusters (shared parents at every level) and keys at both ends of the Morton bits.
    let mut keys = random_keys(4000, 60, 9, 4);
    keys.extend([
        [-(1 << 15), 0, 5],
        [(1 << 15) - 1, -(1 << 15), 0],
        [7, 7, 7],
    ]);
    let hashed = |set: &VoxelSet| {
        VoxelSet {
            morton_level: None,
            ..set.clone()
        }
        .coarsen()
    };
    let (mut level, _) = VoxelSet::from_keys_spatial(&keys);
    assert_eq!(level.morton_level, Some(0));
    let mut shared = 0;
    for l in 1..=5 {
        let (coarse, parent_of, slots) = level.coarsen();
        let (want, want_parent_of, want_slots) = hashed(&level);
        assert_eq!(coarse.keys, want.keys, "level {l}");
        assert_eq!(
            (parent_of, slots),
            (want_parent_of, want_slots),
            "level {l}"
        );
        assert_eq!(coarse.morton_level, Some(l));
        shared += level.len() - coarse.len();
        level = coarse;
    }
    assert!(shared > 3000, "the levels merge voxels: {shared}");
    // A key beyond the 16 bits leaves the order inexact: the hash numbers the parents.
    keys.push([1 << 16, 0, 0]);
    let (far, _) = VoxelSet::from_keys_spatial(&keys);
    assert_eq!(far.morton_level, None);
    let (coarse, parent_of, _) = far.coarsen();
    let (want, want_parent_of, _) = hashed(&far);
    assert_eq!((coarse.keys, parent_of), (want.keys, want_parent_of));
}

#[test]
fn spatial_voxel_set_sorted_by_codes_alone_is_the_sort_by_code_key_and_input() {
    // Repeats, and both ends of the 16 bits.
    let mut keys = random_keys(5000, 30, 4, 6);
    keys.extend([
        [-(1 << 15), (1 << 15) - 1, 0],
        [-(1 << 15), (1 << 15) - 1, 0],
    ]);
    let u = |v: i32| (v as u32).wrapping_add(1 << 15);
    let mut order: Vec<(u64, VoxelKey, usize)> = keys
        .iter()
        .enumerate()
        .map(|(i, k)| {
            (
                crate::spatial::morton::morton_code(u(k[0]), u(k[1]), u(k[2])),
                *k,
                i,
            )
        })
        .collect();
    order.sort_unstable();
    let mut want = Vec::new();
    let mut want_members = vec![0; keys.len()];
    for (_, key, i) in order {
        if want.last() != Some(&key) {
            want.push(key);
        }
        want_members[i] = want.len() - 1;
    }
    let (set, members) = VoxelSet::from_keys_spatial(&keys);
    assert_eq!(set.morton_level, Some(0), "every key is inside the code");
    assert_eq!((set.keys, members), (want, want_members));
}

/// `n` keys uniform in `[-xy, xy)²  × [-z, z)`, with repeats where the box is small.
fn random_keys(n: usize, xy: i32, z: i32, seed: u64) -> Vec<VoxelKey> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            [
                rng.random_range(-xy..xy),
                rng.random_range(-xy..xy),
                rng.random_range(-z..z),
            ]
        })
        .collect()
}
