//! Voxel sets and kernel maps: which input voxel each output voxel reads at each of the 27
//! offsets of a 3×3×3 kernel, computed in Rust from a hash map over integer voxel coordinates.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};
use std::sync::{Arc, OnceLock};

use burn::tensor::{Device, Int, Tensor, TensorData};
use rayon::prelude::*;

use super::cpu::TapPairs;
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

/// The voxels of one resolution level.
#[derive(Debug, Clone, Default)]
pub struct VoxelSet {
    pub keys: Vec<VoxelKey>,
    /// `Some(l)` when this is level `l` of a finest level in exact Morton order (every key
    /// inside the code's 16 bits, [`from_keys_spatial`](Self::from_keys_spatial)): then the
    /// voxels that share a parent are adjacent, and [`coarsen`](Self::coarsen) needs no hash.
    morton_level: Option<u32>,
}

impl VoxelSet {
    /// Unique keys of `keys`, indexed in order of first appearance, plus, for each input, the
    /// index of its voxel.
    pub fn from_keys(keys: impl IntoIterator<Item = VoxelKey>) -> (Self, Vec<usize>) {
        let keys = keys.into_iter();
        let mut set = VoxelSet::default();
        // Sized for all-distinct keys up front: growing the table rehashes every key so far.
        let mut lookup =
            VoxelLookup::with_capacity_and_hasher(keys.size_hint().0, Default::default());
        let members = keys
            .map(|key| {
                let next = set.keys.len();
                *lookup.entry(key).or_insert_with(|| {
                    set.keys.push(key);
                    next
                })
            })
            .collect();
        (set, members)
    }

    /// Unique keys of `keys` in Morton (Z-curve) order, plus, for each input, the index of its
    /// voxel. Neighbouring voxels get nearby indices, so a convolution's taps read rows close
    /// to each other: in first-appearance order the voxels of a scene follow its points, which
    /// come from farthest point sampling and so are spread on purpose, and every tap but the
    /// centre read a row from anywhere in a table larger than the L2 cache.
    pub fn from_keys_spatial(keys: &[VoxelKey]) -> (Self, Vec<usize>) {
        let u = |v: i32| (v as u32).wrapping_add(1 << 15);
        let code = |k: &VoxelKey| crate::spatial::morton::morton_code(u(k[0]), u(k[1]), u(k[2]));
        let in_code = |v: i32| (-(1 << 15)..1 << 15).contains(&v);
        let exact = keys.iter().all(|k| k.iter().all(|&v| in_code(v)));
        // (code, key, input) in the order of the sort by all three.
        let order: Vec<(VoxelKey, u32)> = if exact {
            // Every coordinate fits the code's 16 bits, so equal codes are equal keys, and a
            // stable radix sort on the 48-bit codes alone keeps the inputs of one key in order.
            let mut coded: Vec<(u64, u32)> = keys
                .par_iter()
                .map(code)
                .zip(0..keys.len() as u32)
                .collect();
            crate::spatial::radix::sort_by_key(&mut coded, 48, |&(m, _)| m);
            coded
                .into_iter()
                .map(|(_, i)| (keys[i as usize], i))
                .collect()
        } else {
            // Bits 0..16 of each offset coordinate; the full key breaks ties, so equal keys
            // are adjacent whatever their size.
            let mut coded: Vec<(u64, VoxelKey, u32)> = keys
                .par_iter()
                .enumerate()
                .map(|(i, k)| (code(k), *k, i as u32))
                .collect();
            coded.par_sort_unstable();
            coded.into_iter().map(|(_, k, i)| (k, i)).collect()
        };
        let mut set = VoxelSet {
            keys: Vec::new(),
            morton_level: exact.then_some(0),
        };
        let mut members = vec![0usize; keys.len()];
        for (key, i) in order {
            if set.keys.last() != Some(&key) {
                set.keys.push(key);
            }
            members[i as usize] = set.keys.len() - 1;
        }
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
    ///
    /// The parents are numbered in order of first appearance either way. In Morton order a
    /// level-`l` ancestor is a function of the top bits of the finest voxels' codes, since
    /// `(k + 2¹⁵) >> l = floor(k / 2ˡ) + 2¹⁵⁻ˡ` on each axis; so the voxels under one parent
    /// are a run, and a run-length pass numbers them as the hash did, at a tenth of its time.
    pub fn coarsen(&self) -> (VoxelSet, Vec<usize>, Vec<usize>) {
        let parent = |k: &VoxelKey| [k[0].div_euclid(2), k[1].div_euclid(2), k[2].div_euclid(2)];
        let (coarse, parent_of) = match self.morton_level {
            Some(l) if l < 15 => {
                let mut coarse = VoxelSet {
                    keys: Vec::with_capacity(self.len()),
                    morton_level: Some(l + 1),
                };
                let parent_of = self
                    .keys
                    .iter()
                    .map(|k| {
                        let p = parent(k);
                        if coarse.keys.last() != Some(&p) {
                            coarse.keys.push(p);
                        }
                        coarse.keys.len() - 1
                    })
                    .collect();
                (coarse, parent_of)
            }
            _ => VoxelSet::from_keys(self.keys.iter().map(parent)),
        };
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
/// voxel at `key[j] + offset[k]`, or `voxels.len()` (a zero row) where there is none. `u32`:
/// half the memory of `usize` to fill and read, and a level never holds 2³² voxels.
///
/// A merge, not a search: with the voxels sorted by (x, y, z), the keys `key + (dx, dy, -1)`
/// of one column offset come in the same order, so one cursor per offset walks the sorted
/// voxels once and finds each voxel's three neighbours of that column where it stops. Nine
/// linear passes over the level replaced nine hash lookups and a binary search per voxel, which
/// made this table most of a hierarchy's cost.
pub fn submanifold_table(voxels: &VoxelSet) -> Vec<u32> {
    let keys = &voxels.keys;
    // Packed keys compare as one integer and sort by radix; a level with a key too far out
    // for 21 bits per axis merges on the keys themselves.
    if let Some(packed) = keys.iter().map(packed_key).collect::<Option<Vec<u64>>>() {
        let mut sorted: Vec<(u64, u32)> = packed.into_iter().zip(0..).collect();
        crate::spatial::radix::sort_by_key(&mut sorted, 3 * PACKED_BITS, |&(k, _)| k);
        let column = |k: u64, dx: i32, dy: i32| {
            k.wrapping_add_signed(
                ((dx as i64) << (2 * PACKED_BITS)) + ((dy as i64) << PACKED_BITS) - 1,
            )
        };
        let dz = |found: u64, target: u64| {
            (found >> PACKED_BITS == target >> PACKED_BITS && found - target <= 2)
                .then(|| (found - target) as usize)
        };
        return merge_neighbours(&sorted, column, dz);
    }
    let mut sorted: Vec<(VoxelKey, u32)> = keys.iter().copied().zip(0..).collect();
    sorted.par_sort_unstable();
    let column = |k: VoxelKey, dx: i32, dy: i32| [k[0] + dx, k[1] + dy, k[2] - 1];
    let dz = |found: VoxelKey, target: VoxelKey| {
        (found[..2] == target[..2] && found[2] - target[2] <= 2)
            .then(|| (found[2] - target[2]) as usize)
    };
    merge_neighbours(&sorted, column, dz)
}

/// Bits per axis of a packed key.
const PACKED_BITS: u32 = 21;

/// `key` as one integer that orders like the key (x, then y, then z), each axis offset by
/// 2²⁰ so that the key and its ±1 neighbours stay within their 21 bits; `None` beyond that.
fn packed_key(key: &VoxelKey) -> Option<u64> {
    let half = 1i64 << (PACKED_BITS - 1);
    let axis = |v: i32| {
        let v = v as i64 + half;
        (1..(1 << PACKED_BITS) - 1).contains(&v).then_some(v as u64)
    };
    Some((axis(key[0])? << (2 * PACKED_BITS)) | (axis(key[1])? << PACKED_BITS) | axis(key[2])?)
}

/// The neighbour table from the voxels sorted by key, `(key, voxel)`: `column(key, dx, dy)` is
/// the key at offset (dx, dy, -1), and `dz(found, target)` the z step 0..=2 from `target` to
/// `found` when `found` is in its column and at most 2 above it.
///
/// Each task walks a run of the sorted voxels with one cursor per column offset and writes
/// each voxel's whole row where the table keeps it, so the rows are neither built in sorted
/// order and copied back nor filled in nine passes.
fn merge_neighbours<K: Ord + Copy + Send + Sync>(
    sorted: &[(K, u32)],
    column: impl Fn(K, i32, i32) -> K + Sync,
    dz: impl Fn(K, K) -> Option<usize> + Sync,
) -> Vec<u32> {
    let n = sorted.len();
    let mut table = vec![n as u32; n * 27];
    let rows = SharedRows(table.as_mut_ptr());
    let rows = &rows;
    sorted.par_chunks(MERGE_CHUNK).for_each(|sources| {
        let columns: [(i32, i32); 9] =
            std::array::from_fn(|c| (c as i32 / 3 - 1, c as i32 % 3 - 1));
        let mut cursors = columns.map(|(dx, dy)| {
            let first = column(sources[0].0, dx, dy);
            sorted.partition_point(|&(k, _)| k < first)
        });
        for &(key, voxel) in sources {
            assert!((voxel as usize) < n, "voxel {voxel} of {n}");
            // SAFETY: `table` holds `n * 27` entries and outlives the tasks; `voxel < n`, and
            // each voxel is in `sorted` once (both callers number them `0..n`), so this row is
            // written by this task alone.
            let row =
                unsafe { std::slice::from_raw_parts_mut(rows.0.add(voxel as usize * 27), 27) };
            for (c, &(dx, dy)) in columns.iter().enumerate() {
                let target = column(key, dx, dy);
                let cursor = &mut cursors[c];
                while *cursor < n && sorted[*cursor].0 < target {
                    *cursor += 1;
                }
                for &(k, i) in &sorted[*cursor..(*cursor + 3).min(n)] {
                    let Some(step) = dz(k, target) else { break };
                    row[c * 3 + step] = i;
                }
            }
        }
    });
    table
}

/// The neighbour table's base pointer, shared by the tasks that fill its disjoint rows.
struct SharedRows(*mut u32);

// SAFETY: the tasks write disjoint rows through it (see `merge_neighbours`).
unsafe impl Sync for SharedRows {}

/// Voxels per parallel task of [`submanifold_table`]; each task starts its cursors with a
/// binary search.
const MERGE_CHUNK: usize = 2048;

/// Stride-2, k=2 table from a fine level to its coarse level, `[coarse * 8]`: entry
/// `p * 8 + slot` is the fine voxel in that child slot of parent `p`, or `fine` (a zero row).
pub fn downsample_table(parent_of: &[usize], slots: &[usize], coarse: usize) -> Vec<u32> {
    let fine = parent_of.len() as u32;
    let mut table = vec![fine; coarse * 8];
    for (f, (&parent, &slot)) in parent_of.iter().zip(slots).enumerate() {
        table[parent * 8 + slot] = f as u32;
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
/// The inference kernel reads the CPU neighbour table alone. burn's autodiff path needs index
/// tensors, built on first use and kept: submanifold maps run one gather → matmul →
/// scatter-add per non-empty offset (at the model's resolutions most voxels are isolated, so
/// skipping missing taps beats gathering all 27 taps of every voxel into one dense matmul,
/// measured 2-3× slower there); down maps gather the 8 child slots of every parent at once
/// (one matmul, no scatter). Building those tensors for every forward cost as much as the
/// whole inference convolution, hence lazily.
#[derive(Debug, Clone)]
pub struct KernelMap {
    pub inputs: usize,
    pub outputs: usize,
    /// Taps per output (27 or 8).
    pub offsets: usize,
    /// `[outputs * offsets]` input rows (`inputs` for a missing tap) on the CPU, for the
    /// inference kernel ([`gathered_conv`](super::cpu::gathered_conv)).
    pub neighbours: Arc<Vec<u32>>,
    /// Down maps: `[inputs]` rows `parent * 8 + slot`, which the transposed (up) convolution
    /// reads; `None` for a submanifold map.
    child_slots: Option<Arc<[u32]>>,
    /// Down maps, burn path: `child_slots` as an index tensor.
    child_rows: OnceLock<Tensor<1, Int>>,
    /// Inference: the neighbour table's pairs by tile and tap, built on first use.
    tap_pairs: OnceLock<Arc<TapPairs>>,
    /// Down maps, inference: the pairs of the transposed (up) convolution, each fine voxel
    /// reading its parent in its child slot.
    transposed: OnceLock<Arc<TapPairs>>,
    device: Device,
    /// Submanifold maps, burn path: the pairs of each non-centre offset with any.
    pairs: OnceLock<Arc<Vec<OffsetPairs>>>,
    /// Down maps, burn path: the neighbour table as an index tensor.
    table: OnceLock<Tensor<1, Int>>,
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
        Self::with_table([n, n], 27, submanifold_table(voxels), None, device)
    }

    /// The k=2 stride-2 map from a level to the next coarser one (see [`VoxelSet::coarsen`]).
    pub fn downsample(
        parent_of: &[usize],
        slots: &[usize],
        coarse: usize,
        device: &Device,
    ) -> Self {
        let child_slots: Arc<[u32]> = parent_of
            .iter()
            .zip(slots)
            .map(|(&p, &s)| (p * 8 + s) as u32)
            .collect();
        Self::with_table(
            [parent_of.len(), coarse],
            8,
            downsample_table(parent_of, slots, coarse),
            Some(child_slots),
            device,
        )
    }

    /// A map of `[inputs, outputs]` rows from its neighbour table, with none of the index
    /// tensors or pairs built yet: each path builds what it reads on first use.
    fn with_table(
        [inputs, outputs]: [usize; 2],
        offsets: usize,
        neighbours: Vec<u32>,
        child_slots: Option<Arc<[u32]>>,
        device: &Device,
    ) -> Self {
        Self {
            inputs,
            outputs,
            offsets,
            neighbours: Arc::new(neighbours),
            child_slots,
            child_rows: OnceLock::new(),
            tap_pairs: OnceLock::new(),
            transposed: OnceLock::new(),
            device: device.clone(),
            pairs: OnceLock::new(),
            table: OnceLock::new(),
        }
    }

    /// Whether this is a down map (8 child slots per output) rather than a submanifold one.
    pub fn is_down(&self) -> bool {
        self.child_slots.is_some()
    }

    /// Down maps: the rows `parent * 8 + slot` of every fine voxel as an index tensor (burn
    /// path of the transposed convolution).
    pub fn child_rows(&self) -> &Tensor<1, Int> {
        self.child_rows.get_or_init(|| {
            let rows: Vec<usize> = self
                .child_slots
                .as_deref()
                .unwrap_or_else(|| unreachable!("transposed convolution needs a down map"))
                .iter()
                .map(|&r| r as usize)
                .collect();
            index_tensor(&rows, &self.device)
        })
    }

    /// The pairs the inference kernel ([`gathered_conv`](super::cpu::gathered_conv)) runs on.
    pub fn tap_pairs(&self) -> &TapPairs {
        self.tap_pairs
            .get_or_init(|| Arc::new(TapPairs::new(&self.neighbours, self.offsets, self.inputs)))
    }

    /// Down maps: the pairs of the transposed (up) convolution, which the inference kernel
    /// runs as an 8-tap convolution from the coarse level to the fine one.
    pub fn transposed_tap_pairs(&self) -> &TapPairs {
        self.transposed.get_or_init(|| {
            let slots = self
                .child_slots
                .as_deref()
                .unwrap_or_else(|| unreachable!("transposed convolution needs a down map"));
            let mut table = vec![self.outputs as u32; self.inputs * 8];
            for (fine, &row) in slots.iter().enumerate() {
                table[fine * 8 + (row % 8) as usize] = row / 8;
            }
            Arc::new(TapPairs::new(&table, 8, self.outputs))
        })
    }

    /// Down maps: the neighbour table as an index tensor (burn path).
    pub fn table(&self) -> &Tensor<1, Int> {
        self.table.get_or_init(|| {
            let rows: Vec<usize> = self.neighbours.iter().map(|&i| i as usize).collect();
            index_tensor(&rows, &self.device)
        })
    }

    /// Submanifold maps: the input → output pairs of every non-centre offset with any (burn
    /// path).
    pub fn pairs(&self) -> &[OffsetPairs] {
        self.pairs.get_or_init(|| {
            let n = self.inputs as u32;
            let table = &self.neighbours;
            let pairs = (0..27)
                .into_par_iter()
                .filter(|&k| k != CENTER_OFFSET)
                .filter_map(|k| {
                    let (input, output): (Vec<usize>, Vec<usize>) = (0..self.outputs)
                        .filter_map(|j| {
                            let i = table[j * 27 + k];
                            (i != n).then_some((i as usize, j))
                        })
                        .unzip();
                    (!input.is_empty()).then_some((k, input, output))
                })
                .collect::<Vec<_>>()
                .into_iter()
                .map(|(offset, input, output)| OffsetPairs {
                    offset,
                    input: index_tensor(&input, &self.device),
                    output: index_tensor(&output, &self.device),
                })
                .collect();
            Arc::new(pairs)
        })
    }

    /// Down maps: for each coarse voxel, its child when it has exactly one.
    pub fn only_children(&self) -> Vec<Option<usize>> {
        debug_assert!(self.is_down());
        let missing = self.inputs as u32;
        self.neighbours
            .chunks_exact(self.offsets)
            .map(|slots| {
                let mut present = slots.iter().filter(|&&i| i != missing);
                match (present.next(), present.next()) {
                    (Some(&child), None) => Some(child as usize),
                    _ => None,
                }
            })
            .collect()
    }

    /// Multiply-adds per channel pair that hit an existing voxel (the useful work).
    pub fn taps(table: &[u32], inputs: usize) -> usize {
        table.iter().filter(|&&i| i as usize != inputs).count()
    }
}

#[cfg(test)]
mod tests;
