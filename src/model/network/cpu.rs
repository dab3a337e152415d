//! The inference path's data and kernels: [`Rows`] (row-major features on the CPU, what every
//! layer's `infer` reads and returns), a row-tiled [`matmul`], and the sparse convolution's
//! kernel [`gathered_conv`].
//!
//! Why a path beside burn's at all: at 25,000 voxels the network's tensors are a few MB, and
//! burn's Flex backend spends more time allocating, copying and dispatching each operation
//! (a norm is seven of them) than computing it. The inference path runs each layer as one or
//! two passes over plain rows, with the same parameters of the same module tree; training
//! (autodiff) keeps burn's path, and tests hold the two to 1e-5 relative.
//!
//! The sparse convolution is output-stationary: each output voxel's channels are accumulated
//! in registers over its taps (27 for a submanifold map, 8 for a down or up map) and input
//! channels, then stored once, with rows in parallel tiles (rayon) that own their outputs.
//! At the model's resolutions a voxel has two or three taps, so per-offset GEMMs (one gather
//! → GEMM → scatter per offset, tried first, through the `gemm` crate) spent their time in the
//! gathers and scatters of 40-row blocks: 13 GFLOP/s, against this kernel's (see `bench
//! model`). The body is compiled for AVX-512, AVX2 + FMA and the baseline, picked at run time.
//!
//! burn's own path ([`SparseConv::forward`](super::SparseConv::forward) with autodiff) makes a
//! whole-scene gather, matmul and scatter-add tensor per offset: 26 passes over memory far
//! larger than any cache.
//!
//! The sums are the same products added in another order, so the two paths agree to rounding
//! (the tests ask 1e-5 relative).

use std::cell::Cell;

use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;

/// `[len, cols]` row-major features.
#[derive(Debug, Clone, PartialEq)]
pub struct Rows {
    pub values: Vec<f32>,
    pub cols: usize,
}

impl Rows {
    pub fn new(values: Vec<f32>, cols: usize) -> Self {
        debug_assert!(cols > 0 && values.len().is_multiple_of(cols));
        Self { values, cols }
    }

    pub fn len(&self) -> usize {
        self.values.len() / self.cols.max(1)
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    pub fn row(&self, i: usize) -> &[f32] {
        &self.values[i * self.cols..(i + 1) * self.cols]
    }

    pub fn from_tensor(tensor: Tensor<2>) -> Self {
        let [_, cols] = tensor.dims();
        Self::new(tensor_vec(tensor), cols)
    }

    pub fn into_tensor(self, device: &Device) -> Tensor<2> {
        let rows = self.len();
        Tensor::from_data(TensorData::new(self.values, [rows, self.cols]), device)
    }

    /// The rows `indices`, in that order.
    pub fn select(&self, indices: &[usize]) -> Self {
        let mut values = Vec::with_capacity(indices.len() * self.cols);
        for &i in indices {
            values.extend_from_slice(self.row(i));
        }
        Self::new(values, self.cols)
    }

    /// The columns of `parts` side by side (all with the same rows).
    pub fn concat_cols(parts: &[&Rows]) -> Self {
        let rows = parts.first().map_or(0, |p| p.len());
        let cols = parts.iter().map(|p| p.cols).sum();
        let mut values = Vec::with_capacity(rows * cols);
        for i in 0..rows {
            for part in parts {
                values.extend_from_slice(part.row(i));
            }
        }
        Self::new(values, cols)
    }

    /// `max(v, 0)` (`slope` 0) or LeakyReLU with `slope`, in place.
    pub fn leaky_relu(&mut self, slope: f32) {
        for v in &mut self.values {
            if *v < 0.0 {
                *v *= slope;
            }
        }
    }
}

/// A float tensor's values, row-major.
pub fn tensor_vec<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    tensor
        .into_data()
        .try_into_vec::<f32>()
        .unwrap_or_else(|e| unreachable!("float tensors hold f32 here: {e:?}"))
}

/// `x · w` for `w` `[x.cols, cout]` row-major, in parallel row tiles.
pub fn matmul(x: &Rows, w: &[f32], cout: usize) -> Rows {
    let cin = x.cols;
    debug_assert_eq!(w.len(), cin * cout);
    let mut out = vec![0.0f32; x.len() * cout];
    if cout > 0 && !x.is_empty() {
        // One block per thread (and a few spare): each GEMM call packs its operands, which
        // costs more than a 256-row product.
        let block = x.len().div_ceil(2 * rayon::current_num_threads()).max(TILE);
        out.par_chunks_mut(block * cout)
            .zip(x.values.par_chunks(block * cin))
            .for_each(|(dst, lhs)| {
                let rows = lhs.len() / cin;
                matmul_into(
                    dst,
                    lhs,
                    w,
                    [rows, cin, cout],
                    false,
                    gemm::Parallelism::None,
                )
            });
    }
    Rows::new(out, cout)
}

/// Rows per parallel task: enough to amortise rayon's scheduling, few enough that a scene of
/// 20,000 voxels still gives every thread dozens of tasks.
pub const TILE: usize = 256;

thread_local! {
    static REFERENCE: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` with every sparse convolution on this thread taking burn's tensor path instead of
/// this kernel: the old path, kept for training (autodiff) and as the reference that tests and
/// `bench model` compare against.
pub fn with_reference_convolution<T>(f: impl FnOnce() -> T) -> T {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            REFERENCE.with(|r| r.set(self.0));
        }
    }
    let _restore = Restore(REFERENCE.with(|r| r.replace(true)));
    f()
}

/// Whether this thread asked for burn's path ([`with_reference_convolution`]).
pub fn reference_requested() -> bool {
    REFERENCE.with(Cell::get)
}

/// `out[j] = Σ_k x[table[j·taps + k]] · weight[k]` over the taps that exist, row-major.
///
/// - `x`: `[inputs, cin]` input features.
/// - `table`: `[outputs · taps]` input rows; `inputs` marks a missing tap.
/// - `weight`: `[taps, cin, cout]`.
///
/// Returns `[outputs, cout]`.
pub fn gathered_conv(
    x: &[f32],
    cin: usize,
    table: &[u32],
    taps: usize,
    weight: &[f32],
    cout: usize,
) -> Vec<f32> {
    let inputs = x.len() / cin.max(1);
    let outputs = table.len() / taps.max(1);
    debug_assert_eq!(x.len(), inputs * cin);
    debug_assert_eq!(weight.len(), taps * cin * cout);
    let mut out = vec![0.0f32; outputs * cout];
    if outputs == 0 || cout == 0 {
        return out;
    }
    let conv = Conv {
        x,
        cin,
        table,
        taps,
        weight,
        cout,
        missing: inputs as u32,
    };
    let kernel = select_kernel();
    out.par_chunks_mut(TILE * cout)
        .enumerate()
        .for_each(|(tile, out_tile)| kernel(&conv, tile * TILE, out_tile));
    out
}

/// The operands of one [`gathered_conv`].
struct Conv<'a> {
    x: &'a [f32],
    cin: usize,
    table: &'a [u32],
    taps: usize,
    weight: &'a [f32],
    cout: usize,
    missing: u32,
}

type TileKernel = fn(&Conv<'_>, usize, &mut [f32]);

/// The widest instruction set this CPU has, checked once: the same Rust body compiled three
/// times, for AVX-512, for AVX2 with FMA, and for the target's baseline.
fn select_kernel() -> TileKernel {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return |c, first, out| {
                // SAFETY: AVX-512F was detected on this CPU just above.
                unsafe { conv_tile_avx512(c, first, out) }
            };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return |c, first, out| {
                // SAFETY: AVX2 and FMA were detected on this CPU just above.
                unsafe { conv_tile_avx2(c, first, out) }
            };
        }
    }
    |c, first, out| conv_tile::<false>(c, first, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn conv_tile_avx512(c: &Conv<'_>, first: usize, out: &mut [f32]) {
    conv_tile::<true>(c, first, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn conv_tile_avx2(c: &Conv<'_>, first: usize, out: &mut [f32]) {
    conv_tile::<true>(c, first, out)
}

/// One tile of output rows, output-stationary: each row's channels are accumulated in
/// registers over its taps and input channels, then stored once. No gather buffer, no
/// scatter: a tap's input row is read where it lies (most voxels have two or three taps), and
/// the weights stay in L1/L2. `FMA` uses fused multiply-adds (only where the CPU has them).
#[inline(always)]
fn conv_tile<const FMA: bool>(c: &Conv<'_>, first: usize, out: &mut [f32]) {
    // The common widths in one pass: every input row is read once per tap and more
    // accumulator chains are in flight.
    match c.cout {
        16 => return channel_block::<16, FMA>(c, first, out, 0),
        24 => return channel_block::<24, FMA>(c, first, out, 0),
        32 => return channel_block::<32, FMA>(c, first, out, 0),
        48 => return channel_block::<48, FMA>(c, first, out, 0),
        64 => return channel_block::<64, FMA>(c, first, out, 0),
        _ => {}
    }
    let mut d0 = 0;
    while d0 < c.cout {
        let width = c.cout - d0;
        if width >= 32 {
            channel_block::<32, FMA>(c, first, out, d0);
            d0 += 32;
        } else if width >= 16 {
            channel_block::<16, FMA>(c, first, out, d0);
            d0 += 16;
        } else if width >= 8 {
            channel_block::<8, FMA>(c, first, out, d0);
            d0 += 8;
        } else if width >= 4 {
            channel_block::<4, FMA>(c, first, out, d0);
            d0 += 4;
        } else {
            channel_block::<1, FMA>(c, first, out, d0);
            d0 += 1;
        }
    }
}

/// Output channels `d0..d0 + B` of every row of the tile, in the order that suits the tile's
/// density: row by row where voxels have few neighbours (the fine levels of a noisy scene,
/// where a row's few taps hit weights already in L1), tap by tap where they have many (the
/// coarse levels, up to 27 taps, whose weights row by row would stream from L2). Measured on
/// 2 cores: row-major 74 vs tap-major 91 GFLOP/s at 17 taps per voxel, 65 vs 57 at 4.6.
#[inline(always)]
fn channel_block<const B: usize, const FMA: bool>(
    c: &Conv<'_>,
    first: usize,
    out: &mut [f32],
    d0: usize,
) {
    let rows = out.len() / c.cout;
    let present = c.table[first * c.taps..(first + rows) * c.taps]
        .iter()
        .filter(|&&i| i != c.missing)
        .count();
    if present > 8 * rows {
        channel_block_by_tap::<B, FMA>(c, first, out, d0)
    } else {
        channel_block_by_row::<B, FMA>(c, first, out, d0)
    }
}

/// Output channels `d0..d0 + B` of every row of the tile, row by row: each row's sum stays in
/// registers over all its taps and is stored once. Two accumulators (even and odd
/// input channels) keep two independent chains of multiply-adds in flight, since one chain
/// waits on the latency of every add.
#[inline(always)]
fn channel_block_by_row<const B: usize, const FMA: bool>(
    c: &Conv<'_>,
    first: usize,
    out: &mut [f32],
    d0: usize,
) {
    let (cin, cout, taps) = (c.cin, c.cout, c.taps);
    let step = |acc: &mut [f32; B], xv: f32, w: &[f32]| {
        let w: &[f32; B] = w
            .try_into()
            .unwrap_or_else(|_| unreachable!("a block of B channels"));
        for d in 0..B {
            acc[d] = if FMA {
                xv.mul_add(w[d], acc[d])
            } else {
                acc[d] + xv * w[d]
            };
        }
    };
    for (local, out_row) in out.chunks_exact_mut(cout).enumerate() {
        let j = first + local;
        let mut even = [0.0f32; B];
        let mut odd = [0.0f32; B];
        for (k, &i) in c.table[j * taps..(j + 1) * taps].iter().enumerate() {
            if i == c.missing {
                continue;
            }
            let i = i as usize;
            let x_row = &c.x[i * cin..(i + 1) * cin];
            let w_k = &c.weight[k * cin * cout..(k + 1) * cin * cout];
            let pairs = cin / 2;
            for p in 0..pairs {
                let (a, b) = (2 * p, 2 * p + 1);
                step(&mut even, x_row[a], &w_k[a * cout + d0..a * cout + d0 + B]);
                step(&mut odd, x_row[b], &w_k[b * cout + d0..b * cout + d0 + B]);
            }
            if cin % 2 == 1 {
                let a = cin - 1;
                step(&mut even, x_row[a], &w_k[a * cout + d0..a * cout + d0 + B]);
            }
        }
        for d in 0..B {
            out_row[d0 + d] = even[d] + odd[d];
        }
    }
}

/// Output channels `d0..d0 + B` of every row of the tile, tap by tap: one tap's weights
/// (`[in, B]`, up to 9 KiB at 48 channels) stay in L1 while every row of the tile that has the
/// tap reads them, where a row-by-row order streamed all 27 taps' weights from L2 for every
/// row. A row's partial sum is loaded from and stored to the tile (L1) once per tap; within a
/// tap two accumulators (even and odd input channels) keep two chains of multiply-adds in
/// flight.
#[inline(always)]
fn channel_block_by_tap<const B: usize, const FMA: bool>(
    c: &Conv<'_>,
    first: usize,
    out: &mut [f32],
    d0: usize,
) {
    let (cin, cout, taps) = (c.cin, c.cout, c.taps);
    let rows = out.len() / cout;
    let step = |acc: &mut [f32; B], xv: f32, w: &[f32]| {
        let w: &[f32; B] = w
            .try_into()
            .unwrap_or_else(|_| unreachable!("a block of B channels"));
        for d in 0..B {
            acc[d] = if FMA {
                xv.mul_add(w[d], acc[d])
            } else {
                acc[d] + xv * w[d]
            };
        }
    };
    for k in 0..taps {
        let w_k = &c.weight[k * cin * cout..(k + 1) * cin * cout];
        for local in 0..rows {
            let i = c.table[(first + local) * taps + k];
            if i == c.missing {
                continue;
            }
            let i = i as usize;
            let x_row = &c.x[i * cin..(i + 1) * cin];
            let target = &mut out[local * cout + d0..local * cout + d0 + B];
            let mut even: [f32; B] = (&*target)
                .try_into()
                .unwrap_or_else(|_| unreachable!("a block of B channels"));
            let mut odd = [0.0f32; B];
            for p in 0..cin / 2 {
                let (a, b) = (2 * p, 2 * p + 1);
                step(&mut even, x_row[a], &w_k[a * cout + d0..a * cout + d0 + B]);
                step(&mut odd, x_row[b], &w_k[b * cout + d0..b * cout + d0 + B]);
            }
            if cin % 2 == 1 {
                let a = cin - 1;
                step(&mut even, x_row[a], &w_k[a * cout + d0..a * cout + d0 + B]);
            }
            for d in 0..B {
                target[d] = even[d] + odd[d];
            }
        }
    }
}

/// Seconds of one `n`×`n`×`n` SGEMM through the same `gemm` crate on every thread: the
/// ceiling `bench model` sets the convolution against, measured in the same run.
pub fn sgemm_seconds(n: usize) -> f64 {
    let a: Vec<f32> = (0..n * n).map(|i| (i % 7) as f32 * 0.1).collect();
    let b: Vec<f32> = (0..n * n).map(|i| (i % 5) as f32 * 0.1).collect();
    let mut c = vec![0.0f32; n * n];
    let start = std::time::Instant::now();
    matmul_into(
        &mut c,
        &a,
        &b,
        [n, n, n],
        false,
        gemm::Parallelism::Rayon(0),
    );
    let seconds = start.elapsed().as_secs_f64();
    std::hint::black_box(c);
    seconds
}

/// `dst[m, n] (+)= lhs[m, k] · rhs[k, n]` for `[m, k, n]`, all row-major and contiguous;
/// `Parallelism::None` inside already parallel tiles.
fn matmul_into(
    dst: &mut [f32],
    lhs: &[f32],
    rhs: &[f32],
    [m, k, n]: [usize; 3],
    accumulate: bool,
    parallelism: gemm::Parallelism,
) {
    assert!(dst.len() >= m * n && lhs.len() >= m * k && rhs.len() >= k * n);
    // SAFETY: the three slices hold at least the m×n, m×k and k×n row-major elements the
    // strides below address (checked above), and `dst` does not alias the inputs (a `&mut`).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            lhs.as_ptr(),
            1,
            k as isize,
            rhs.as_ptr(),
            1,
            n as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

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
        for (inputs, outputs, taps, cin, cout) in [
            (3000, 2500, 27, 5, 7),
            (900, 2100, 8, 16, 3),
            (10, 1, 27, 1, 1),
        ] {
            let x: Vec<f32> = (0..inputs * cin)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let w: Vec<f32> = (0..taps * cin * cout)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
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
            let got = gathered_conv(&x, cin, &table, taps, &w, cout);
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
    fn reference_switch_is_scoped_to_the_closure() {
        assert!(!reference_requested());
        let inside = with_reference_convolution(reference_requested);
        assert!(inside);
        assert!(!reference_requested());
    }
}
