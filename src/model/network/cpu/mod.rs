//! The inference path's data and kernels: [`Rows`] (row-major features on the CPU, what every
//! layer's `infer` reads and returns), the sparse convolution's kernel [`gathered_conv`] and
//! the dense layers' [`dense`] on the same register blocks.
//!
//! Why a path beside burn's at all: at 25,000 voxels the network's tensors are a few MB, and
//! burn's Flex backend spends more time allocating, copying and dispatching each operation
//! (a norm is seven of them) than computing it. The inference path runs each layer as one or
//! two passes over plain rows, with the same parameters of the same module tree; training
//! (autodiff) keeps burn's path, and tests hold the two to 1e-5 relative.
//!
//! The sparse convolution's kernel ([`gathered_conv`] on [`TapPairs`]) is the submodule
//! `conv`, re-exported here; why it is built as it is, is told there. The per-element passes
//! are in [`elementwise`].

use std::cell::Cell;

use burn::tensor::{Device, Tensor, TensorData};

mod conv;
pub mod elementwise;

pub use conv::{CONV_TILE, TapPairs, dense, gathered_conv};

/// Keeps freed memory in the process, for the binary and the Python module to call once at
/// start. The inference path allocates every layer's output afresh (a few MB each at 25,000
/// points); glibc's malloc serves such blocks from `mmap` and unmaps them on free, or trims
/// the heap top, so each forward faulted all its pages in again: 15% of a forward's samples
/// were page faults. A fixed 32 MiB mmap threshold (its maximum on 64-bit glibc; larger
/// blocks, as at the lidiff preset, still map) and no trimming make the freed blocks the next
/// layer's: a 25,000-point forward ran 0.21-0.27 s → 0.14-0.21 s in interleaved runs on 2
/// cores. mimalloc (tried as the global allocator) did not help: 0.25-0.27 s. The cost:
/// memory is not handed back between layers, and in the Python module this holds for the
/// whole interpreter process; `complete`'s peak RSS measured 109 MiB against 94-103 before.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu", target_pointer_width = "64"))]
    {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            // SAFETY: mallopt only sets allocator parameters and takes glibc's arena lock; its
            // manual marks it MT-unsafe against concurrent mallopt calls, which the Once rules
            // out. A refused value (0 returned) leaves glibc's defaults, which are correct too.
            unsafe {
                libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
                libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
            }
        });
    }
}

/// The instruction sets the inference kernels ([`gathered_conv`], [`dense`] and the
/// [`elementwise`] passes) are compiled for, widest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// AVX-512F with AVX2 and FMA.
    Avx512,
    /// AVX2 with FMA.
    Avx2,
    /// The target's baseline.
    Baseline,
}

impl Isa {
    /// The widest set this CPU runs: the one check behind every kernel's choice, so that the
    /// `unsafe` calls of the wide builds rest on one detection.
    pub fn widest() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            if has!("avx2") && has!("fma") {
                return if has!("avx512f") {
                    Isa::Avx512
                } else {
                    Isa::Avx2
                };
            }
        }
        Isa::Baseline
    }
}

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
        elementwise::leaky_relu(&mut self.values, slope);
    }
}

/// A float tensor's values, row-major.
pub fn tensor_vec<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    tensor
        .into_data()
        .try_into_vec::<f32>()
        .unwrap_or_else(|e| unreachable!("float tensors hold f32 here: {e:?}"))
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

/// Seconds of one `n`×`n`×`n` SGEMM through the same `gemm` crate on every thread: the
/// ceiling `bench model` sets the convolution against, measured in the same run.
pub fn sgemm_seconds(n: usize) -> f64 {
    let a: Vec<f32> = (0..n * n).map(|i| (i % 7) as f32 * 0.1).collect();
    let b: Vec<f32> = (0..n * n).map(|i| (i % 5) as f32 * 0.1).collect();
    // Written before the clock starts (a zeroed allocation would fault its pages in inside
    // the product); the product overwrites it.
    let mut c = vec![1.0f32; n * n];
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

    #[test]
    fn dense_gives_the_gemm_crates_bits_at_the_networks_shapes() {
        // `dense` replaced `gemm` in the dense layers on the claim that both add the same
        // products in the same order; a `gemm` that changed its order would fail here.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        // lite: the modulations' offset and output layers (3 or 48 inputs, 16 to 48 outputs),
        // the condition's (48 → 48) and timestep's (one row, 32 → 32 or 48) layers, the
        // residual projections (16 → 24, 24 → 32, 32 → 48, 64 → 32, 48 → 24, 32 → 16) and the
        // head (22 → 20 → 3); tiny's widths 8 and 12; lidiff's widest (384 → 256) and its head (102 → 20).
        for (rows, cin, cout) in [
            (25_000, 3, 48),
            (24_000, 48, 32),
            (25_000, 48, 16),
            (24_000, 48, 24),
            (2_000, 48, 48),
            (1, 32, 32),
            (1, 32, 48),
            (25_000, 16, 24),
            (24_000, 24, 32),
            (23_000, 32, 48),
            (18_000, 64, 32),
            (23_000, 48, 24),
            (24_000, 32, 16),
            (25_000, 22, 20),
            (25_000, 20, 3),
            (2_000, 8, 12),
            (2_000, 12, 8),
            (3_000, 384, 256),
            (3_000, 102, 20),
        ] {
            let x: Vec<f32> = (0..rows * cin)
                .map(|_| rng.random_range(-2.0..2.0))
                .collect();
            let w: Vec<f32> = (0..cin * cout)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let mut expected = vec![0.0f32; rows * cout];
            matmul_into(
                &mut expected,
                &x,
                &w,
                [rows, cin, cout],
                false,
                gemm::Parallelism::None,
            );
            let got = dense(&x, cin, &w, cout);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert!(bits(&got) == bits(&expected), "{rows} x {cin} -> {cout}");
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
