//! Sparse voxel convolution. Kernel maps are computed in Rust from a hash map over integer voxel
//! coordinates. Without autodiff (every forward of `complete`, the frozen teacher in
//! distillation) the layer runs the register-blocked kernel of
//! [`cpu`](super::cpu). With autodiff it is built from burn primitives, each
//! kernel offset one gather → matmul → scatter-add: that decomposition backpropagates at the
//! speed of its parts, whereas one big gather followed by `narrow` per offset is
//! pathologically slow in burn's autodiff. Both paths read the same weight parameter.

use burn::module::{Module, Param};
use burn::tensor::activation::relu;
use burn::tensor::{Device, IndexingUpdateOp, Tensor, TensorData};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;

use super::cpu::{Rows, TILE, dense, elementwise, gathered_conv, reference_requested, tensor_vec};
use super::voxels::{CENTER_OFFSET, KernelMap};

/// Whether a layer called with burn tensors takes the inference path: neither the input nor
/// the layer's weights carry autodiff, and the caller did not ask for burn's path
/// ([`with_reference_convolution`](super::cpu::with_reference_convolution)).
pub fn uses_inference_path<const A: usize, const B: usize>(
    input: &Tensor<A>,
    weight: &Tensor<B>,
) -> bool {
    !(input.is_autodiff() || weight.is_autodiff() || reference_requested())
}

/// Normal(0, std) weights from a seeded generator, as a parameter.
pub fn normal_param<const D: usize>(
    shape: [usize; D],
    std: f32,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Param<Tensor<D>> {
    let n: usize = shape.iter().product();
    let values: Vec<f32> = (0..n)
        .map(|_| {
            let z: f32 = StandardNormal.sample(rng);
            z * std
        })
        .collect();
    Param::from_data(TensorData::new(values, shape), device)
}

/// A constant-filled parameter.
pub fn constant_param<const D: usize>(
    shape: [usize; D],
    value: f32,
    device: &Device,
) -> Param<Tensor<D>> {
    let n: usize = shape.iter().product();
    Param::from_data(TensorData::new(vec![value; n], shape), device)
}

/// Sparse convolution with one `[in, out]` weight per kernel offset (27 for submanifold 3×3×3,
/// 8 for the k=2 down and transposed up convolutions). No bias: a normalisation follows.
#[derive(Module, Debug)]
pub struct SparseConv {
    /// `[offsets, in, out]`.
    pub weight: Param<Tensor<3>>,
}

impl SparseConv {
    /// He initialisation over the fan-in `offsets * in`.
    pub fn new(
        offsets: usize,
        inputs: usize,
        outputs: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let std = (2.0 / (offsets * inputs) as f32).sqrt();
        Self {
            weight: normal_param([offsets, inputs, outputs], std, rng, device),
        }
    }

    /// Submanifold or down convolution: `features` `[map.inputs, in]` → `[map.outputs, out]`.
    pub fn forward(&self, features: Tensor<2>, map: &KernelMap) -> Tensor<2> {
        let weight = self.weight.val();
        if uses_inference_path(&features, &weight) {
            return self
                .infer(&Rows::from_tensor(features), map)
                .into_tensor(&weight.device());
        }
        let [offsets, cin, cout] = weight.dims();
        debug_assert_eq!(offsets, map.offsets);
        let offset_weight = |k: usize| weight.clone().narrow(0, k, 1).reshape([cin, cout]);
        if map.is_down() {
            let table = map.table();
            let zero = Tensor::zeros([1, cin], &features.device());
            let padded = Tensor::cat(vec![features, zero], 0);
            let gathered = padded
                .select(0, table.clone())
                .reshape([map.outputs, offsets * cin]);
            return gathered.matmul(weight.reshape([offsets * cin, cout]));
        }
        let mut out = features.clone().matmul(offset_weight(CENTER_OFFSET));
        for pairs in map.pairs() {
            let contribution = features
                .clone()
                .select(0, pairs.input.clone())
                .matmul(offset_weight(pairs.offset));
            out = out.select_assign(0, pairs.output.clone(), contribution, IndexingUpdateOp::Add);
        }
        out
    }

    /// The inference path: `[map.inputs, in]` rows → `[map.outputs, out]`, small GEMMs over
    /// the map's tap pairs ([`gathered_conv`]).
    pub fn infer(&self, x: &Rows, map: &KernelMap) -> Rows {
        let [offsets, cin, cout] = self.weight.dims();
        debug_assert_eq!(offsets, map.offsets);
        debug_assert_eq!((x.len(), x.cols), (map.inputs, cin));
        let w = tensor_vec(self.weight.val());
        Rows::new(
            gathered_conv(&x.values, cin, map.tap_pairs(), &w, cout),
            cout,
        )
    }

    /// The inference path of [`forward_transposed`](Self::forward_transposed): each fine voxel
    /// reads its parent through its child slot's weight, an 8-tap convolution with one tap each.
    pub fn infer_transposed(&self, x: &Rows, map: &KernelMap) -> Rows {
        let [offsets, cin, cout] = self.weight.dims();
        debug_assert_eq!(offsets, map.offsets);
        debug_assert_eq!((x.len(), x.cols), (map.outputs, cin));
        let w = tensor_vec(self.weight.val());
        Rows::new(
            gathered_conv(&x.values, cin, map.transposed_tap_pairs(), &w, cout),
            cout,
        )
    }

    /// Transposed k=2 convolution along the down map `map`: coarse `features`
    /// `[map.outputs, in]` → fine `[map.inputs, out]`, each fine voxel reading its parent
    /// through the weight of its child slot.
    pub fn forward_transposed(&self, features: Tensor<2>, map: &KernelMap) -> Tensor<2> {
        let weight = self.weight.val();
        let [offsets, cin, cout] = weight.dims();
        let rows = map.child_rows().clone();
        let all_slots = weight.swap_dims(0, 1).reshape([cin, offsets * cout]);
        features
            .matmul(all_slots)
            .reshape([map.outputs * offsets, cout])
            .select(0, rows)
    }
}

/// Fully connected layer `[n, in] → [n, out]` (also the 1×1×1 sparse convolution).
#[derive(Module, Debug)]
pub struct Dense {
    /// `[in, out]`.
    pub weight: Param<Tensor<2>>,
    pub bias: Param<Tensor<1>>,
}

impl Dense {
    /// PyTorch's default-like uniform fan-in scaling, drawn as a normal of the same variance.
    pub fn new(inputs: usize, outputs: usize, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        let std = (1.0 / inputs as f32).sqrt();
        Self {
            weight: normal_param([inputs, outputs], std, rng, device),
            bias: constant_param([outputs], 0.0, device),
        }
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        x.matmul(self.weight.val()) + self.bias.val().unsqueeze_dim(0)
    }

    pub fn infer(&self, x: &Rows) -> Rows {
        let [_, cout] = self.weight.dims();
        let mut out = Rows::new(
            dense(&x.values, x.cols, &tensor_vec(self.weight.val()), cout),
            cout,
        );
        let bias = tensor_vec(self.bias.val());
        out.values
            .par_chunks_mut(TILE * cout)
            .for_each(|rows| elementwise::add_row(rows, &bias));
        out
    }
}

/// Per-channel normalisation over all voxels of the scene, with a learned scale and shift.
/// With one scene per batch this is what batch norm computes in training; using it in
/// evaluation too avoids running statistics, so train and inference behave alike.
#[derive(Module, Debug)]
pub struct VoxelNorm {
    pub gamma: Param<Tensor<1>>,
    pub beta: Param<Tensor<1>>,
}

impl VoxelNorm {
    pub fn new(channels: usize, device: &Device) -> Self {
        Self {
            gamma: constant_param([channels], 1.0, device),
            beta: constant_param([channels], 0.0, device),
        }
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let (var, mean) = x.clone().var_mean_bias(0);
        let normalised = (x - mean) / (var + 1e-5).sqrt();
        normalised * self.gamma.val().unsqueeze_dim(0) + self.beta.val().unsqueeze_dim(0)
    }

    /// The inference path, in place, with the ReLU that follows most norms fused in
    /// (`relu` false for the norms before a residual sum). The statistics are summed in f64
    /// in two passes, so they are at least as exact as burn's f32 reduction.
    pub fn infer(&self, x: &mut Rows, relu: bool) {
        let c = x.cols;
        let n = x.len().max(1) as f64;
        let sums = |mean: Option<&[f64]>| -> Vec<f64> {
            x.values
                .par_chunks(TILE * c)
                .map(|chunk| {
                    let mut acc = vec![0.0f64; c];
                    match mean {
                        None => elementwise::add_columns(chunk, &mut acc),
                        Some(mean) => elementwise::add_squared_deviations(chunk, mean, &mut acc),
                    }
                    acc
                })
                .reduce(
                    || vec![0.0; c],
                    |mut a, b| {
                        a.iter_mut().zip(&b).for_each(|(a, b)| *a += b);
                        a
                    },
                )
        };
        let mean: Vec<f64> = sums(None).iter().map(|s| s / n).collect();
        let var: Vec<f64> = sums(Some(&mean)).iter().map(|s| s / n).collect();
        let gamma = tensor_vec(self.gamma.val());
        let beta = tensor_vec(self.beta.val());
        let scale: Vec<f32> = (0..c)
            .map(|j| (gamma[j] as f64 / (var[j] + 1e-5).sqrt()) as f32)
            .collect();
        let shift: Vec<f32> = (0..c)
            .map(|j| (beta[j] as f64 - mean[j] * scale[j] as f64) as f32)
            .collect();
        x.values
            .par_chunks_mut(TILE * c)
            .for_each(|chunk| elementwise::scale_shift(chunk, &scale, &shift, relu));
    }
}

/// Submanifold conv → norm → ReLU.
#[derive(Module, Debug)]
pub struct ConvBlock {
    pub conv: SparseConv,
    pub norm: VoxelNorm,
}

impl ConvBlock {
    pub fn new(inputs: usize, outputs: usize, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        Self {
            conv: SparseConv::new(27, inputs, outputs, rng, device),
            norm: VoxelNorm::new(outputs, device),
        }
    }

    pub fn forward(&self, x: Tensor<2>, map: &KernelMap) -> Tensor<2> {
        relu(self.norm.forward(self.conv.forward(x, map)))
    }

    pub fn infer(&self, x: &Rows, map: &KernelMap) -> Rows {
        let mut y = self.conv.infer(x, map);
        self.norm.infer(&mut y, true);
        y
    }
}

/// Down (k=2, stride 2) or transposed up convolution → norm → ReLU.
#[derive(Module, Debug)]
pub struct ResampleBlock {
    pub conv: SparseConv,
    pub norm: VoxelNorm,
}

impl ResampleBlock {
    pub fn new(inputs: usize, outputs: usize, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        Self {
            conv: SparseConv::new(8, inputs, outputs, rng, device),
            norm: VoxelNorm::new(outputs, device),
        }
    }

    /// Down convolution along `map`.
    pub fn forward(&self, x: Tensor<2>, map: &KernelMap) -> Tensor<2> {
        relu(self.norm.forward(self.conv.forward(x, map)))
    }

    /// Transposed (up) convolution back along the down map `map`.
    pub fn forward_transposed(&self, x: Tensor<2>, map: &KernelMap) -> Tensor<2> {
        relu(self.norm.forward(self.conv.forward_transposed(x, map)))
    }

    pub fn infer(&self, x: &Rows, map: &KernelMap) -> Rows {
        let mut y = self.conv.infer(x, map);
        self.norm.infer(&mut y, true);
        y
    }

    pub fn infer_transposed(&self, x: &Rows, map: &KernelMap) -> Rows {
        let mut y = self.conv.infer_transposed(x, map);
        self.norm.infer(&mut y, true);
        y
    }
}

/// MinkowskiEngine's residual block: two submanifold convs with norms, plus a 1×1 projection
/// when the width changes, then ReLU of the sum.
#[derive(Module, Debug)]
pub struct ResidualBlock {
    pub conv1: SparseConv,
    pub norm1: VoxelNorm,
    pub conv2: SparseConv,
    pub norm2: VoxelNorm,
    pub projection: Option<Dense>,
    pub projection_norm: Option<VoxelNorm>,
}

impl ResidualBlock {
    pub fn new(inputs: usize, outputs: usize, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        let (projection, projection_norm) = if inputs == outputs {
            (None, None)
        } else {
            (
                Some(Dense::new(inputs, outputs, rng, device)),
                Some(VoxelNorm::new(outputs, device)),
            )
        };
        Self {
            conv1: SparseConv::new(27, inputs, outputs, rng, device),
            norm1: VoxelNorm::new(outputs, device),
            conv2: SparseConv::new(27, outputs, outputs, rng, device),
            norm2: VoxelNorm::new(outputs, device),
            projection,
            projection_norm,
        }
    }

    pub fn forward(&self, x: Tensor<2>, map: &KernelMap) -> Tensor<2> {
        let main = relu(self.norm1.forward(self.conv1.forward(x.clone(), map)));
        let main = self.norm2.forward(self.conv2.forward(main, map));
        let skip = match (&self.projection, &self.projection_norm) {
            (Some(projection), Some(norm)) => norm.forward(projection.forward(x)),
            _ => x,
        };
        relu(main + skip)
    }

    pub fn infer(&self, x: &Rows, map: &KernelMap) -> Rows {
        let mut main = self.conv1.infer(x, map);
        self.norm1.infer(&mut main, true);
        let mut main = self.conv2.infer(&main, map);
        self.norm2.infer(&mut main, false);
        let projected;
        let skip = match (&self.projection, &self.projection_norm) {
            (Some(projection), Some(norm)) => {
                let mut p = projection.infer(x);
                norm.infer(&mut p, false);
                projected = p;
                &projected
            }
            _ => x,
        };
        main.values
            .par_chunks_mut(TILE * main.cols)
            .zip(skip.values.par_chunks(TILE * main.cols))
            .for_each(|(m, s)| elementwise::add_relu(m, s));
        main
    }
}

#[cfg(test)]
mod dense_tests;
