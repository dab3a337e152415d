//! The sparse convolution's inference kernel, [`gathered_conv`], and the pairs it runs on.
//!
//! The sparse convolution runs on a kernel map's (output, input) pairs, bucketed once per map
//! by tile of output rows and by tap ([`TapPairs`]). Within a tile, each tap's pairs go six at
//! a time through a register block (six rows × 16 or 32 channels, the sums in registers over
//! the input channels): a small GEMM whose weight vectors serve six rows per load, with no
//! gather buffer and no scatter (a pair's input row is read where it lies; its output row is
//! in the tile, in L2). At the model's resolutions a voxel has two or three taps, which is
//! what defeated the earlier designs: per-offset gather → GEMM → scatter through the `gemm`
//! crate spent its time in the gathers and scatters of 40-row blocks (13 GFLOP/s), and a
//! row-at-a-time register kernel loaded a weight vector for every multiply-add (26-29% of the
//! same-run SGEMM; this one: see `bench model`). The body is compiled for AVX-512, AVX2 + FMA
//! and the baseline, picked at run time.
//!
//! burn's own path ([`SparseConv::forward`](super::super::SparseConv::forward) with
//! autodiff) makes a whole-scene gather, matmul and scatter-add tensor per offset: 26 passes
//! over memory far larger than any cache.
//!
//! The sums are the same products added in another order, so the two paths agree to rounding
//! (the tests ask 1e-5 relative).

use rayon::prelude::*;

use super::Isa;

/// A kernel map's (output, input) pairs, bucketed by tile of [`CONV_TILE`] output rows and,
/// within a tile, by tap: what [`gathered_conv`] runs on. Built once per map and shared by every
/// convolution on its level (a UNet level runs several); bucketing inside each convolution
/// cost a third of a 32 → 32 layer at two or three taps per voxel, since it reads all 27 table
/// entries of every row to find them.
#[derive(Debug, Clone)]
pub struct TapPairs {
    taps: usize,
    inputs: usize,
    outputs: usize,
    /// `[tiles · (taps + 1)]`: tile `t`'s pairs of tap `k` are
    /// `pairs[starts[t·(taps+1) + k]..starts[t·(taps+1) + k + 1]]`.
    starts: Vec<u32>,
    pairs: Vec<Pair>,
}

/// One (output row within its tile, input row) pair of a tap.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Pair {
    out: u32,
    input: u32,
}

impl TapPairs {
    /// The pairs of `table` (`[outputs · taps]` input rows; `inputs` marks a missing tap), for
    /// kernels of 1 to 27 taps (3×3×3 at most) and fewer than 2³² input rows.
    pub fn new(table: &[u32], taps: usize, inputs: usize) -> Self {
        assert!((1..=27).contains(&taps) && table.len().is_multiple_of(taps));
        assert!(inputs < u32::MAX as usize, "{inputs} input rows");
        let missing = inputs as u32;
        let tiles: Vec<(Vec<u32>, Vec<Pair>)> = table
            .par_chunks(CONV_TILE * taps)
            .map(|tile| {
                let mut starts = vec![0u32; taps + 1];
                for entry in tile.chunks_exact(taps) {
                    for (k, &i) in entry.iter().enumerate() {
                        starts[k + 1] += u32::from(i != missing);
                    }
                }
                for k in 0..taps {
                    starts[k + 1] += starts[k];
                }
                let mut pairs = vec![Pair::default(); starts[taps] as usize];
                let mut next = starts.clone();
                for (local, entry) in tile.chunks_exact(taps).enumerate() {
                    for (k, &i) in entry.iter().enumerate() {
                        if i != missing {
                            assert!(i < missing, "input row {i} of {inputs}");
                            pairs[next[k] as usize] = Pair {
                                out: local as u32,
                                input: i,
                            };
                            next[k] += 1;
                        }
                    }
                }
                (starts, pairs)
            })
            .collect();
        let total: usize = tiles.iter().map(|(_, p)| p.len()).sum();
        assert!(total <= u32::MAX as usize, "too many taps for u32 offsets");
        let mut starts = Vec::with_capacity(tiles.len() * (taps + 1));
        let mut pairs = Vec::with_capacity(total);
        for (tile_starts, tile_pairs) in tiles {
            let base = pairs.len() as u32;
            starts.extend(tile_starts.iter().map(|s| s + base));
            pairs.extend(tile_pairs);
        }
        Self {
            taps,
            inputs,
            outputs: table.len() / taps,
            starts,
            pairs,
        }
    }

    /// Multiply-adds per channel pair (the taps that exist).
    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }
}

/// `out[j] = Σ_k x[table[j·taps + k]] · weight[k]` over the taps that exist, row-major, for
/// the `table` of `pairs` ([`TapPairs::new`]).
///
/// - `x`: `[inputs, cin]` input features.
/// - `weight`: `[taps, cin, cout]`.
///
/// Returns `[outputs, cout]`.
pub fn gathered_conv(
    x: &[f32],
    cin: usize,
    pairs: &TapPairs,
    weight: &[f32],
    cout: usize,
) -> Vec<f32> {
    let (taps, outputs) = (pairs.taps, pairs.outputs);
    assert_eq!(weight.len(), taps * cin * cout);
    assert_eq!(x.len(), pairs.inputs * cin, "input rows of another map");
    let conv = Conv {
        x,
        cin,
        weight,
        cout,
    };
    by_tiles(&conv, outputs, |kernel, tile, out_tile| {
        let starts = &pairs.starts[tile * (taps + 1)..(tile + 1) * (taps + 1)];
        kernel(&conv, starts, &pairs.pairs, out_tile)
    })
}

/// `x · weight` for `x` `[rows, cin]` and `weight` `[cin, cout]`, row-major: a dense layer as
/// the one-tap convolution whose every output row reads its own input row.
///
/// The same register blocks as [`gathered_conv`] at AVX-512 width, with no packing, in place
/// of the `gemm` crate's AVX2 kernel: a scene's per-voxel dense layers (the modulations,
/// projections and the head, 20 a forward at the `lite` preset) have 3 to 64 input channels,
/// where packing costs as much as the product. Each output is the same multiply-adds in the same order as `gemm`'s (input
/// channels in order from zero), so the values are the same bits.
pub fn dense(x: &[f32], cin: usize, weight: &[f32], cout: usize) -> Vec<f32> {
    assert_eq!(weight.len(), cin * cout);
    assert!(cin > 0 && x.len().is_multiple_of(cin));
    let rows = x.len() / cin;
    assert!(rows < u32::MAX as usize, "{rows} rows");
    let conv = Conv {
        x,
        cin,
        weight,
        cout,
    };
    by_tiles(&conv, rows, |kernel, tile, out_tile| {
        let first = tile * CONV_TILE;
        let pairs: Vec<Pair> = (0..out_tile.len() / cout)
            .map(|local| Pair {
                out: local as u32,
                input: (first + local) as u32,
            })
            .collect();
        kernel(&conv, &[0, pairs.len() as u32], &pairs, out_tile)
    })
}

/// The `[outputs, cout]` result of `conv`, tile by tile of [`CONV_TILE`] rows in parallel:
/// `tile(kernel, t, rows)` fills tile `t`'s rows (zeroed) with this CPU's kernel.
fn by_tiles(
    conv: &Conv<'_>,
    outputs: usize,
    tile: impl Fn(TileKernel, usize, &mut [f32]) + Sync,
) -> Vec<f32> {
    let mut out = vec![0.0f32; outputs * conv.cout];
    if outputs == 0 || conv.cout == 0 || conv.cin == 0 {
        return out;
    }
    let kernel = select_kernel();
    out.par_chunks_mut(CONV_TILE * conv.cout)
        .enumerate()
        .for_each(|(t, rows)| tile(kernel, t, rows));
    out
}

/// The operands of one [`gathered_conv`] or [`dense`].
struct Conv<'a> {
    x: &'a [f32],
    cin: usize,
    weight: &'a [f32],
    cout: usize,
}

/// A tile's kernel: the conv, the tile's tap offsets into the pairs, the pairs, its outputs.
/// No closure on its hot path (only the cold `unreachable!` arms): a closure is its own
/// function, which does not inherit the `target_feature`s of the one it sits in (its
/// `mul_add` became a libm call, 100× slower).
type TileKernel = fn(&Conv<'_>, &[u32], &[Pair], &mut [f32]);

/// The widest instruction set this CPU has, checked once: the same Rust body compiled three
/// times, for AVX-512 (blocks of 32 output channels: two 16-lane registers a row), for AVX2
/// with FMA (blocks of 16: two 8-lane registers), and for the target's baseline. Six rows of
/// two registers are twelve accumulators, which leaves room in either register file for the
/// weights and the broadcast input.
fn select_kernel() -> TileKernel {
    match Isa::widest() {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => |c, starts, pairs, out| {
            // SAFETY: `Isa::widest` detected AVX-512F, AVX2 and FMA on this CPU.
            unsafe { conv_tile_avx512(c, starts, pairs, out) }
        },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => |c, starts, pairs, out| {
            // SAFETY: `Isa::widest` detected AVX2 and FMA on this CPU.
            unsafe { conv_tile_avx2(c, starts, pairs, out) }
        },
        _ => |c, starts, pairs, out| conv_tile::<16, false>(c, starts, pairs, out),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn conv_tile_avx512(c: &Conv<'_>, starts: &[u32], pairs: &[Pair], out: &mut [f32]) {
    conv_tile::<32, true>(c, starts, pairs, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn conv_tile_avx2(c: &Conv<'_>, starts: &[u32], pairs: &[Pair], out: &mut [f32]) {
    conv_tile::<16, true>(c, starts, pairs, out)
}

/// Output rows per tile of the convolution: enough that each of 27 taps has a few register
/// blocks of pairs where voxels have two or three taps, few enough that the tile's sums stay
/// in L2 (128 KiB at 32 channels). Measured 256 to 2048: within noise of each other.
pub const CONV_TILE: usize = 1024;

/// Rows of one register block: six output rows share every weight vector they load.
const MR: usize = 6;

/// One tile of output rows, tap by tap, as small GEMMs: each tap's pairs go six at a time
/// through a register block of six rows × `B` channels that loads each weight vector once for
/// all six rows, broadcasts one input value per row, and keeps its sums in registers over the
/// input channels. The one-row-at-a-time kernel this replaced loaded a weight vector for every
/// multiply-add, so loads, not multiply-adds, bounded it. The tile's outputs stay in L2
/// between taps; a tap's weights (4 KiB at 32 → 32) stay in L1 across its pairs. Every output
/// value is the same sequence of multiply-adds whatever `B` and the block sizes are (taps in
/// order, then input channels in order), so AVX-512 and AVX2 builds agree to the bit.
#[inline(always)]
fn conv_tile<const B: usize, const FMA: bool>(
    c: &Conv<'_>,
    starts: &[u32],
    pairs: &[Pair],
    out: &mut [f32],
) {
    let taps = starts.len() - 1;
    for k in 0..taps {
        let tap = &pairs[starts[k] as usize..starts[k + 1] as usize];
        if tap.is_empty() {
            continue;
        }
        let w_k = &c.weight[k * c.cin * c.cout..(k + 1) * c.cin * c.cout];
        let mut d0 = 0;
        while d0 < c.cout {
            let width = c.cout - d0;
            if width >= B {
                tap_block::<B, FMA>(c, tap, w_k, out, d0);
                d0 += B;
            } else if width >= 16 {
                tap_block::<16, FMA>(c, tap, w_k, out, d0);
                d0 += 16;
            } else if width >= 8 {
                tap_block::<8, FMA>(c, tap, w_k, out, d0);
                d0 += 8;
            } else if width >= 4 {
                tap_block::<4, FMA>(c, tap, w_k, out, d0);
                d0 += 4;
            } else {
                tap_block::<1, FMA>(c, tap, w_k, out, d0);
                d0 += 1;
            }
        }
    }
}

/// Output channels `d0..d0 + W` of every pair of one tap: six pairs a block, then the rest.
#[inline(always)]
fn tap_block<const W: usize, const FMA: bool>(
    c: &Conv<'_>,
    tap: &[Pair],
    w_k: &[f32],
    out: &mut [f32],
    d0: usize,
) {
    let mut blocks = tap.chunks_exact(MR);
    for block in &mut blocks {
        register_block::<MR, W, FMA>(c, block, w_k, out, d0);
    }
    let rest = blocks.remainder();
    match rest.len() {
        0 => {}
        1 => register_block::<1, W, FMA>(c, rest, w_k, out, d0),
        2 => register_block::<2, W, FMA>(c, rest, w_k, out, d0),
        3 => register_block::<3, W, FMA>(c, rest, w_k, out, d0),
        4 => register_block::<4, W, FMA>(c, rest, w_k, out, d0),
        _ => register_block::<5, W, FMA>(c, rest, w_k, out, d0),
    }
}

/// `out[pair.out][d0..d0 + W] += x[pair.input] · w_k[.., d0..d0 + W]` for `R` pairs with
/// distinct outputs, the `R × W` sums in registers over the input channels.
#[inline(always)]
fn register_block<const R: usize, const W: usize, const FMA: bool>(
    c: &Conv<'_>,
    block: &[Pair],
    w_k: &[f32],
    out: &mut [f32],
    d0: usize,
) {
    let (cin, cout) = (c.cin, c.cout);
    let block: &[Pair; R] = block
        .try_into()
        .unwrap_or_else(|_| unreachable!("a block of R pairs"));
    let mut acc = [[0.0f32; W]; R];
    for (a, pair) in acc.iter_mut().zip(block) {
        let o = pair.out as usize * cout + d0;
        a.copy_from_slice(&out[o..o + W]);
    }
    let mut xs: [&[f32]; R] = [&[]; R];
    for (x, pair) in xs.iter_mut().zip(block) {
        let i = pair.input as usize * cin;
        *x = &c.x[i..i + cin];
    }
    for ch in 0..cin {
        let w: &[f32; W] = w_k[ch * cout + d0..ch * cout + d0 + W]
            .try_into()
            .unwrap_or_else(|_| unreachable!("a block of W channels"));
        for r in 0..R {
            let xv = xs[r][ch];
            for d in 0..W {
                acc[r][d] = if FMA {
                    xv.mul_add(w[d], acc[r][d])
                } else {
                    acc[r][d] + xv * w[d]
                };
            }
        }
    }
    for (a, pair) in acc.iter().zip(block) {
        let o = pair.out as usize * cout + d0;
        out[o..o + W].copy_from_slice(a);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// `n` values uniform in [-1, 1).
    fn uniform(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    /// The definition, one product at a time in f64.
    fn naive(
        x: &[f32],
        cin: usize,
        table: &[u32],
        taps: usize,
        w: &[f32],
        cout: usize,
    ) -> Vec<f64> {
        let inputs = (x.len() / cin) as u32;
        let outputs = table.len() / taps;
        let mut out = vec![0.0f64; outputs * cout];
        for j in 0..outputs {
            for k in 0..taps {
                let i = table[j * taps + k];
                if i == inputs {
                    continue;
                }
                for c in 0..cin {
                    for d in 0..cout {
                        out[j * cout + d] +=
                            x[i as usize * cin + c] as f64 * w[(k * cin + c) * cout + d] as f64;
                    }
                }
            }
        }
        out
    }

    #[test]
    fn gathered_conv_equals_the_definition_across_tiles_and_shapes() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        // More outputs than one tile, a ragged last tile, taps missing at random, a full
        // offset (every row) and an identity offset (the centre of a submanifold map).
        // Output widths that take every register block (48 = 32 + 16 or 3 × 16; 29 = 16 + 8 +
        // 4 + 1), input widths odd and even.
        for (inputs, outputs, taps, cin, cout) in [
            (3000, 2500, 27, 5, 7),
            (900, 2100, 8, 16, 3),
            (10, 1, 27, 1, 1),
            (1200, 1500, 27, 24, 48),
            (700, 1100, 8, 17, 29),
        ] {
            let x = uniform(&mut rng, inputs * cin);
            let w = uniform(&mut rng, taps * cin * cout);
            let table: Vec<u32> = (0..outputs * taps)
                .map(|e| {
                    let (j, k) = (e / taps, e % taps);
                    match k {
                        0 => (j % inputs) as u32,
                        1 if outputs <= inputs => j as u32,
                        _ if rng.random_bool(0.3) => rng.random_range(0..inputs) as u32,
                        _ => inputs as u32,
                    }
                })
                .collect();
            let pairs = TapPairs::new(&table, taps, inputs);
            assert_eq!(
                pairs.len(),
                table.iter().filter(|&&i| i as usize != inputs).count()
            );
            let got = gathered_conv(&x, cin, &pairs, &w, cout);
            let expected = naive(&x, cin, &table, taps, &w, cout);
            assert_eq!(got.len(), expected.len());
            for (g, e) in got.iter().zip(&expected) {
                assert!(
                    (*g as f64 - e).abs() <= 1e-5 * e.abs().max(1.0),
                    "{g} vs {e} ({inputs} → {outputs}, {taps} taps, {cin} → {cout})"
                );
            }
        }
    }

    #[test]
    fn dense_equals_the_definition_across_tiles_and_widths() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        // A ragged last tile, and widths that take every register block.
        for (rows, cin, cout) in [(2500, 3, 48), (1100, 48, 29), (7, 22, 20), (1500, 80, 3)] {
            let x = uniform(&mut rng, rows * cin);
            let w = uniform(&mut rng, cin * cout);
            let got = dense(&x, cin, &w, cout);
            for (j, row) in got.chunks_exact(cout).enumerate() {
                for (d, &g) in row.iter().enumerate() {
                    let e: f64 = (0..cin)
                        .map(|c| x[j * cin + c] as f64 * w[c * cout + d] as f64)
                        .sum();
                    assert!(
                        (g as f64 - e).abs() <= 1e-5 * e.abs().max(1.0),
                        "{g} vs {e}"
                    );
                }
            }
        }
    }

    #[test]
    fn every_register_width_gives_the_same_bits() {
        // The AVX-512 build runs 32-channel blocks and the AVX2 build 16-channel ones; each
        // output is meant to be the same fused multiply-adds in the same order either way.
        // Run the AVX-512 instantiation's body here (its `mul_add` a correctly rounded call
        // where the CPU lacks AVX-512) beside the kernel this CPU picks.
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (inputs, outputs, taps, cin, cout) = (1500, 2300, 27, 24, 48);
        let x = uniform(&mut rng, inputs * cin);
        let w = uniform(&mut rng, taps * cin * cout);
        let table: Vec<u32> = (0..outputs * taps)
            .map(|_| {
                if rng.random_bool(0.2) {
                    rng.random_range(0..inputs) as u32
                } else {
                    inputs as u32
                }
            })
            .collect();
        let pairs = TapPairs::new(&table, taps, inputs);
        let picked = gathered_conv(&x, cin, &pairs, &w, cout);
        let conv = Conv {
            x: &x,
            cin,
            weight: &w,
            cout,
        };
        let mut wide = vec![0.0f32; outputs * cout];
        let mut narrow = vec![0.0f32; outputs * cout];
        for ((wide, narrow), starts) in wide
            .chunks_mut(CONV_TILE * cout)
            .zip(narrow.chunks_mut(CONV_TILE * cout))
            .zip(pairs.starts.chunks(taps + 1))
        {
            conv_tile::<32, true>(&conv, starts, &pairs.pairs, wide);
            conv_tile::<16, true>(&conv, starts, &pairs.pairs, narrow);
        }
        assert_eq!(wide, narrow);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("fma") {
            assert_eq!(picked, wide);
        }
    }
}
