//! Voxel sets and kernel maps: which input voxel each output voxel reads at each of the 27
//! offsets of a 3×3×3 kernel, computed in Rust from a hash map over integer voxel coordinates.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use burn::tensor::{Device, Int, Tensor, TensorData};
use rayon::prelude::*;

use crate::geometry::VoxelKey;

/// Multiplicative hash for voxel keys: SipHash (the std default) costs more than the rest of
/// the kernel-map construction.
#[derive(Default, Clone, Copy)]
pub struct VoxelKeyHasher(u64);

impl Hasher for VoxelKeyHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0.rotate_left(8) ^ b as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        }
    }
    fn write_i32(&mut self, v: i32) {
        self.0 = (self.0.rotate_left(21) ^ (v as u32 as u64)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    }
    fn write_usize(&mut self, v: usize) {
        self.0 = (self.0.rotate_left(21) ^ v as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    }
}

/// Voxel key → index, with the fast hasher.
pub type VoxelLookup = HashMap<VoxelKey, usize, BuildHasherDefault<VoxelKeyHasher>>;

/// The voxels of one resolution level, indexed in order of first appearance.
#[derive(Debug, Clone, Default)]
pub struct VoxelSet {
    pub keys: Vec<VoxelKey>,
    pub lookup: VoxelLookup,
}

impl VoxelSet {
    /// Unique keys of `keys` plus, for each input, the index of its voxel.
    pub fn from_keys(keys: impl IntoIterator<Item = VoxelKey>) -> (Self, Vec<usize>) {
        let mut set = VoxelSet::default();
        let members = keys
            .into_iter()
            .map(|key| {
                let next = set.keys.len();
                *set.lookup.entry(key).or_insert_with(|| {
                    set.keys.push(key);
                    next
                })
            })
            .collect();
        (set, members)
    }

    pub fn len(&self) -> usize {
        self.keys.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// The next coarser level (voxels of twice the edge): `floor(key / 2)` per axis, and for
    /// each voxel of `self` its parent index and its child slot `0..8` inside the parent.
    pub fn coarsen(&self) -> (VoxelSet, Vec<usize>, Vec<usize>) {
        let parents = self
            .keys
            .iter()
            .map(|k| [k[0].div_euclid(2), k[1].div_euclid(2), k[2].div_euclid(2)]);
        let (coarse, parent_of) = VoxelSet::from_keys(parents);
        let slots = self
            .keys
            .iter()
            .map(|k| {
                (k[0].rem_euclid(2) * 4 + k[1].rem_euclid(2) * 2 + k[2].rem_euclid(2)) as usize
            })
            .collect();
        (coarse, parent_of, slots)
    }
}

/// The 27 offsets of a 3×3×3 kernel; index `(dx+1)*9 + (dy+1)*3 + (dz+1)`, centre 13.
pub fn kernel_offsets() -> [[i32; 3]; 27] {
    let mut out = [[0; 3]; 27];
    for (i, o) in out.iter_mut().enumerate() {
        *o = [
            (i / 9) as i32 - 1,
            ((i / 3) % 3) as i32 - 1,
            (i % 3) as i32 - 1,
        ];
    }
    out
}

/// Index of the centre offset in [`kernel_offsets`].
pub const CENTER_OFFSET: usize = 13;

/// Submanifold 3×3×3 neighbour table, `[voxels * 27]` row-major: entry `j * 27 + k` is the
/// voxel at `key[j] + offset[k]`, or `voxels.len()` (a zero row) where there is none.
pub fn submanifold_table(voxels: &VoxelSet) -> Vec<usize> {
    let offsets = kernel_offsets();
    let missing = voxels.len();
    voxels
        .keys
        .par_iter()
        .flat_map_iter(|key| {
            offsets.iter().map(move |o| {
                let neighbour = [key[0] + o[0], key[1] + o[1], key[2] + o[2]];
                voxels.lookup.get(&neighbour).copied().unwrap_or(missing)
            })
        })
        .collect()
}

/// Stride-2, k=2 table from a fine level to its coarse level, `[coarse * 8]`: entry
/// `p * 8 + slot` is the fine voxel in that child slot of parent `p`, or `fine` (a zero row).
pub fn downsample_table(parent_of: &[usize], slots: &[usize], coarse: usize) -> Vec<usize> {
    let fine = parent_of.len();
    let mut table = vec![fine; coarse * 8];
    for (f, (&parent, &slot)) in parent_of.iter().zip(slots).enumerate() {
        table[parent * 8 + slot] = f;
    }
    table
}

/// The input → output voxel pairs of one non-centre submanifold offset.
#[derive(Debug, Clone)]
pub struct OffsetPairs {
    pub offset: usize,
    pub input: Tensor<1, Int>,
    pub output: Tensor<1, Int>,
}

/// A kernel map ready for the convolution layers.
///
/// Submanifold maps run one gather → matmul → scatter-add per non-empty offset: at the
/// model's resolutions most voxels are isolated, so skipping missing taps beats gathering all
/// 27 taps of every voxel into one dense matmul (measured 2-3× slower here). Down maps gather
/// the 8 child slots of every parent at once (one matmul, no scatter).
#[derive(Debug, Clone)]
pub struct KernelMap {
    pub inputs: usize,
    pub outputs: usize,
    /// Taps per output (27 or 8).
    pub offsets: usize,
    /// Down maps: `[outputs * 8]` input rows, `inputs` for an empty slot.
    pub table: Option<Tensor<1, Int>>,
    /// Submanifold maps: the pairs of each non-centre offset with any.
    pub pairs: Vec<OffsetPairs>,
    /// Down maps: `[inputs]` rows `parent * 8 + slot`, which the transposed (up) convolution
    /// reads.
    pub child_rows: Option<Tensor<1, Int>>,
}

/// An index tensor on `device`.
pub fn index_tensor(indices: &[usize], device: &Device) -> Tensor<1, Int> {
    let values: Vec<i64> = indices.iter().map(|&i| i as i64).collect();
    let n = values.len();
    Tensor::from_data(TensorData::new(values, [n]), device)
}

impl KernelMap {
    /// The submanifold 3×3×3 map of one level.
    pub fn submanifold(voxels: &VoxelSet, device: &Device) -> Self {
        let n = voxels.len();
        let table = submanifold_table(voxels);
        let pairs = (0..27)
            .into_par_iter()
            .filter(|&k| k != CENTER_OFFSET)
            .filter_map(|k| {
                let (input, output): (Vec<usize>, Vec<usize>) = (0..n)
                    .filter_map(|j| Some((table[j * 27 + k], j)).filter(|p| p.0 != n))
                    .unzip();
                (!input.is_empty()).then_some((k, input, output))
            })
            .collect::<Vec<_>>()
            .into_iter()
            .map(|(offset, input, output)| OffsetPairs {
                offset,
                input: index_tensor(&input, device),
                output: index_tensor(&output, device),
            })
            .collect();
        Self {
            inputs: n,
            outputs: n,
            offsets: 27,
            table: None,
            pairs,
            child_rows: None,
        }
    }

    /// The k=2 stride-2 map from a level to the next coarser one (see [`VoxelSet::coarsen`]).
    pub fn downsample(
        parent_of: &[usize],
        slots: &[usize],
        coarse: usize,
        device: &Device,
    ) -> Self {
        let child_rows: Vec<usize> = parent_of
            .iter()
            .zip(slots)
            .map(|(&p, &s)| p * 8 + s)
            .collect();
        Self {
            inputs: parent_of.len(),
            outputs: coarse,
            offsets: 8,
            table: Some(index_tensor(
                &downsample_table(parent_of, slots, coarse),
                device,
            )),
            pairs: Vec::new(),
            child_rows: Some(index_tensor(&child_rows, device)),
        }
    }

    /// Multiply-adds per channel pair that hit an existing voxel (the useful work).
    pub fn taps(table: &[usize], inputs: usize) -> usize {
        table.iter().filter(|&&i| i != inputs).count()
    }
}

#[cfg(test)]
pub(crate) mod tests {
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
        let mut expected = vec![n; n * 27];
        for (j, kj) in voxels.keys.iter().enumerate() {
            for (i, ki) in voxels.keys.iter().enumerate() {
                let d = [ki[0] - kj[0], ki[1] - kj[1], ki[2] - kj[2]];
                if let Some(k) = offsets.iter().position(|o| *o == d) {
                    expected[j * 27 + k] = i;
                }
            }
        }
        assert_eq!(table, expected);
        // Some voxels have neighbours besides themselves, some taps are missing.
        assert!(KernelMap::taps(&table, n) > n);
        assert!(KernelMap::taps(&table, n) < n * 27);
    }

    #[test]
    fn downsample_table_puts_children_under_floor_halved_parents() {
        let voxels = random_voxels(300, 5, 2);
        let (coarse, parent_of, slots) = voxels.coarsen();
        let table = downsample_table(&parent_of, &slots, coarse.len());
        let mut seen = vec![false; voxels.len()];
        for (entry, &fine) in table.iter().enumerate() {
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
}
