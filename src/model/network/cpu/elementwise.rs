//! The inference path's per-element passes (a norm's statistics and its scale and shift, the
//! modulation's hidden layer and product, the residual sum), each compiled for AVX-512, for
//! AVX2 with FMA and for the target's baseline, and picked at run time like the convolution's
//! kernel.
//!
//! Why: the crate builds for baseline x86-64, whose vectors hold two f64 or four f32, and
//! these passes ran at that width. A norm's variance pass alone (each value widened to f64,
//! its deviation squared and summed) took an eighth of a sampler step's samples, about
//! half as many as the convolutions. Compiled for the widest instruction set they do the
//! same operations on each element in the same order (no fused multiply-adds: Rust does not
//! contract `a * b + c`), so every output is the same bits as before; only the width of the
//! loop changes. The bodies are plain loops: a closure is its own function, which would not
//! inherit the features (see the convolution's note).

/// Defines `pub fn $name(...)`, which runs `$body` compiled for the widest instruction set this
/// CPU has, and beside it `mod $name` with each build (`baseline`, and on x86-64 `avx2` and
/// `avx512`, to be called only where the CPU has them), which the tests compare.
macro_rules! widest {
    ($(#[$meta:meta])* pub fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        pub mod $name {
            #[allow(unused_imports)]
            use super::*;

            #[inline(always)]
            pub fn baseline($($arg: $ty),*) $(-> $ret)? $body
            /// # Safety
            /// Only where the CPU has AVX-512F, AVX2 and FMA.
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx2,fma")]
            pub fn avx512($($arg: $ty),*) $(-> $ret)? {
                baseline($($arg),*)
            }
            /// # Safety
            /// Only where the CPU has AVX2 and FMA.
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            pub fn avx2($($arg: $ty),*) $(-> $ret)? {
                baseline($($arg),*)
            }
        }

        $(#[$meta])*
        pub fn $name($($arg: $ty),*) $(-> $ret)? {
            match $crate::model::network::cpu::Isa::widest() {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `Isa::widest` detected AVX-512F, AVX2 and FMA on this CPU.
                $crate::model::network::cpu::Isa::Avx512 => unsafe { $name::avx512($($arg),*) },
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `Isa::widest` detected AVX2 and FMA on this CPU.
                $crate::model::network::cpu::Isa::Avx2 => unsafe { $name::avx2($($arg),*) },
                _ => $name::baseline($($arg),*),
            }
        }
    };
}
pub(crate) use widest;

widest! {
    /// `acc[j] += row[j]` in f64 for every row of `rows` (`acc.len()` columns), row by row.
    pub fn add_columns(rows: &[f32], acc: &mut [f64]) {
        let c = acc.len();
        for row in rows.chunks_exact(c) {
            for (a, &v) in acc.iter_mut().zip(row) {
                *a += v as f64;
            }
        }
    }
}

widest! {
    /// `acc[j] += (row[j] − mean[j])²` in f64 for every row of `rows`, row by row.
    pub fn add_squared_deviations(rows: &[f32], mean: &[f64], acc: &mut [f64]) {
        let c = acc.len();
        assert_eq!(mean.len(), c);
        for row in rows.chunks_exact(c) {
            for ((a, &v), &m) in acc.iter_mut().zip(row).zip(mean) {
                let d = v as f64 - m;
                *a += d * d;
            }
        }
    }
}

widest! {
    /// `v ← v · scale[j] + shift[j]`, then `max(v, 0)` when `relu`, for every row.
    pub fn scale_shift(rows: &mut [f32], scale: &[f32], shift: &[f32], relu: bool) {
        let c = scale.len();
        assert_eq!(shift.len(), c);
        for row in rows.chunks_exact_mut(c) {
            for ((v, &s), &t) in row.iter_mut().zip(scale).zip(shift) {
                let y = *v * s + t;
                *v = if relu { y.max(0.0) } else { y };
            }
        }
    }
}

widest! {
    /// `h ← LeakyReLU(c[row] + h + t, slope)` for every row of `hidden` (`t.len()` columns),
    /// `c[row]` the row of `condition` that `rows` names for it: the modulation's hidden layer.
    pub fn leaky_sum_rows(
        hidden: &mut [f32],
        rows: &[usize],
        condition: &[f32],
        t: &[f32],
        slope: f32,
    ) {
        let width = t.len();
        for (h, &row) in hidden.chunks_exact_mut(width).zip(rows) {
            let c = &condition[row * width..(row + 1) * width];
            for ((h, &c), &t) in h.iter_mut().zip(c).zip(t) {
                let v = c + *h + t;
                *h = if v < 0.0 { v * slope } else { v };
            }
        }
    }
}

widest! {
    /// `v ← v + bias[j]` for every row of `rows` (`bias.len()` columns): a dense layer's bias.
    pub fn add_row(rows: &mut [f32], bias: &[f32]) {
        for row in rows.chunks_exact_mut(bias.len()) {
            for (v, &b) in row.iter_mut().zip(bias) {
                *v += b;
            }
        }
    }
}

widest! {
    /// `x ← x · w` elementwise.
    pub fn multiply(x: &mut [f32], w: &[f32]) {
        assert_eq!(x.len(), w.len());
        for (x, &w) in x.iter_mut().zip(w) {
            *x *= w;
        }
    }
}

widest! {
    /// `m ← max(m + s, 0)` elementwise: a residual block's sum and ReLU.
    pub fn add_relu(main: &mut [f32], skip: &[f32]) {
        assert_eq!(main.len(), skip.len());
        for (m, &s) in main.iter_mut().zip(skip) {
            *m = (*m + s).max(0.0);
        }
    }
}

widest! {
    /// `v ← v · slope` where `v < 0` (LeakyReLU; `slope` 0 leaves −0 where the value was
    /// negative, as the scalar pass did).
    pub fn leaky_relu(values: &mut [f32], slope: f32) {
        for v in values.iter_mut() {
            if *v < 0.0 {
                *v *= slope;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Uniform values with signed zeros among them (the ReLUs' and the sums' edge cases).
    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|i| match i % 11 {
                3 => 0.0,
                7 => -0.0,
                _ => rng.random_range(-3.0..3.0),
            })
            .collect()
    }

    /// Each kernel against the scalar loop it replaced, bit for bit, at widths that leave
    /// remainders for every vector length.
    #[test]
    fn every_kernel_gives_the_scalar_loops_bits() {
        for c in [1, 3, 16, 24, 29, 48] {
            let rows = values(37 * c, c as u64);
            let other = values(37 * c, 100 + c as u64);
            let mean: Vec<f64> = values(c, 7).iter().map(|&v| v as f64).collect();

            let mut acc = vec![0.5f64; c];
            add_columns(&rows, &mut acc);
            let mut expected = vec![0.5f64; c];
            for row in rows.chunks_exact(c) {
                for j in 0..c {
                    expected[j] += row[j] as f64;
                }
            }
            assert_eq!(acc, expected);

            let mut acc = vec![0.0f64; c];
            add_squared_deviations(&rows, &mean, &mut acc);
            let mut expected = vec![0.0f64; c];
            for row in rows.chunks_exact(c) {
                for j in 0..c {
                    expected[j] += (row[j] as f64 - mean[j]).powi(2);
                }
            }
            assert_eq!(acc, expected);

            let (scale, shift) = (&other[..c], &other[c..2 * c]);
            for relu in [false, true] {
                let mut got = rows.clone();
                scale_shift(&mut got, scale, shift, relu);
                let expected: Vec<f32> = rows
                    .iter()
                    .enumerate()
                    .map(|(i, &v)| {
                        let y = v * scale[i % c] + shift[i % c];
                        if relu { y.max(0.0) } else { y }
                    })
                    .collect();
                assert_eq!(bits(&got), bits(&expected));
            }

            let picks: Vec<usize> = (0..37).map(|i| (i * 7) % 37).collect();
            let t = &other[..c];
            let mut got = rows.clone();
            leaky_sum_rows(&mut got, &picks, &other, t, 0.1);
            let expected: Vec<f32> = (0..37 * c)
                .map(|i| {
                    let (r, j) = (i / c, i % c);
                    let v = other[picks[r] * c + j] + rows[i] + t[j];
                    if v < 0.0 { v * 0.1 } else { v }
                })
                .collect();
            assert_eq!(bits(&got), bits(&expected));

            let mut got = rows.clone();
            add_row(&mut got, &other[..c]);
            let expected: Vec<f32> = rows
                .iter()
                .enumerate()
                .map(|(i, &v)| v + other[i % c])
                .collect();
            assert_eq!(bits(&got), bits(&expected));

            let mut got = rows.clone();
            multiply(&mut got, &other);
            let expected: Vec<f32> = rows.iter().zip(&other).map(|(a, b)| a * b).collect();
            assert_eq!(bits(&got), bits(&expected));

            let mut got = rows.clone();
            add_relu(&mut got, &other);
            let expected: Vec<f32> = rows
                .iter()
                .zip(&other)
                .map(|(a, b)| (a + b).max(0.0))
                .collect();
            assert_eq!(bits(&got), bits(&expected));

            for slope in [0.0, 0.1] {
                let mut got = rows.clone();
                leaky_relu(&mut got, slope);
                let expected: Vec<f32> = rows
                    .iter()
                    .map(|&v| if v < 0.0 { v * slope } else { v })
                    .collect();
                assert_eq!(bits(&got), bits(&expected));
            }
        }
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// The wide builds against the baseline build of the same body, which the host's pick
    /// above does not show on a CPU with AVX-512 (there the AVX2 build never runs).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn every_build_this_cpu_runs_gives_the_baselines_bits() {
        let widest = super::super::Isa::widest();
        let has = |f: &str| match f {
            "avx2" => widest != super::super::Isa::Baseline,
            _ => widest == super::super::Isa::Avx512,
        };
        for c in [3, 16, 29, 48] {
            let rows = values(41 * c, 200 + c as u64);
            let other = values(41 * c, 300 + c as u64);
            let mean: Vec<f64> = values(c, 9).iter().map(|&v| v as f64).collect();
            let mut base = vec![0.0f64; c];
            add_squared_deviations::baseline(&rows, &mean, &mut base);
            let mut shifted = rows.clone();
            scale_shift::baseline(&mut shifted, &other[..c], &other[c..2 * c], true);
            let mut summed = rows.clone();
            add_relu::baseline(&mut summed, &other);
            let mut leaky = rows.clone();
            leaky_relu::baseline(&mut leaky, 0.0);
            for build in ["avx2", "avx512"].into_iter().filter(|b| has(b)) {
                let (mut acc, mut s, mut a, mut l) =
                    (vec![0.0f64; c], rows.clone(), rows.clone(), rows.clone());
                // SAFETY: `Isa::widest` detected the build's features on this CPU.
                unsafe {
                    if build == "avx2" {
                        add_squared_deviations::avx2(&rows, &mean, &mut acc);
                        scale_shift::avx2(&mut s, &other[..c], &other[c..2 * c], true);
                        add_relu::avx2(&mut a, &other);
                        leaky_relu::avx2(&mut l, 0.0);
                    } else {
                        add_squared_deviations::avx512(&rows, &mean, &mut acc);
                        scale_shift::avx512(&mut s, &other[..c], &other[c..2 * c], true);
                        add_relu::avx512(&mut a, &other);
                        leaky_relu::avx512(&mut l, 0.0);
                    }
                }
                let f64_bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(f64_bits(&acc), f64_bits(&base), "{build}, {c} columns");
                assert_eq!(bits(&s), bits(&shifted), "{build}, {c} columns");
                assert_eq!(bits(&a), bits(&summed), "{build}, {c} columns");
                assert_eq!(bits(&l), bits(&leaky), "{build}, {c} columns");
            }
        }
    }
}
