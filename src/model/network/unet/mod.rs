//! The LiDiff-style network: a condition encoder on the input scan and a sparse UNet that
//! predicts the noise ε of every point of a noisy scene.

use burn::module::Module;
use burn::tensor::activation::leaky_relu;
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::error::Result;
use crate::geometry::Point;

use super::condition::{Condition, ConditionEncoder};
use super::cpu::{Rows, TILE, elementwise};
use super::hierarchy::{INPUT_FEATURES, SparseHierarchy};
use super::sparse_conv::{
    ConvBlock, Dense, ResampleBlock, ResidualBlock, constant_param, normal_param,
    uses_inference_path,
};
use crate::model::config::ModelConfig;

/// A down stage: k=2 stride-2 conv, then residual blocks widening to the stage's width.
#[derive(Module, Debug)]
pub struct DownStage {
    pub down: ResampleBlock,
    pub blocks: Vec<ResidualBlock>,
}

/// An up stage: k=2 transposed conv, concatenation with the skip, then residual blocks.
#[derive(Module, Debug)]
pub struct UpStage {
    pub up: ResampleBlock,
    pub blocks: Vec<ResidualBlock>,
}

/// Stem plus down stages, shared by the condition encoder and the UNet's first half.
#[derive(Module, Debug)]
pub struct SparseEncoder {
    pub stem: Vec<ConvBlock>,
    pub stages: Vec<DownStage>,
}

impl SparseEncoder {
    pub fn new(config: &ModelConfig, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        Self::with_inputs(
            INPUT_FEATURES,
            &config.channels,
            config.residual_blocks,
            rng,
            device,
        )
    }

    /// An encoder over `inputs` features per voxel with the stem and down-stage widths of
    /// `channels` (`2 * stages + 1` entries; the up-stage widths are the caller's).
    pub fn with_inputs(
        inputs: usize,
        channels: &[usize],
        residual_blocks: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let c = channels;
        let stem = vec![
            ConvBlock::new(inputs, c[0], rng, device),
            ConvBlock::new(c[0], c[0], rng, device),
        ];
        let stages = (0..channels.len() / 2)
            .map(|l| DownStage {
                down: ResampleBlock::new(c[l], c[l], rng, device),
                blocks: residual_stack(c[l], c[l + 1], residual_blocks, rng, device),
            })
            .collect();
        Self { stem, stages }
    }

    pub(crate) fn forward_stem(&self, h: &SparseHierarchy) -> Tensor<2> {
        self.forward_stem_on(h.features.clone(), h)
    }

    /// The stem on input features of the caller's own (the refiner adds scan context).
    pub fn forward_stem_on(&self, features: Tensor<2>, h: &SparseHierarchy) -> Tensor<2> {
        let mut x = features;
        for block in &self.stem {
            x = block.forward(x, &h.submanifold[0]);
        }
        x
    }

    pub fn forward_stage(&self, l: usize, x: Tensor<2>, h: &SparseHierarchy) -> Tensor<2> {
        let stage = &self.stages[l];
        let mut x = stage.down.forward(x, &h.down[l]);
        for block in &stage.blocks {
            x = block.forward(x, &h.submanifold[l + 1]);
        }
        x
    }

    /// The inference path of [`forward_stem_on`](Self::forward_stem_on).
    pub fn infer_stem(&self, features: &Rows, h: &SparseHierarchy) -> Rows {
        let mut x = self.stem[0].infer(features, &h.submanifold[0]);
        for block in &self.stem[1..] {
            x = block.infer(&x, &h.submanifold[0]);
        }
        x
    }

    /// The inference path of [`forward_stage`](Self::forward_stage).
    pub fn infer_stage(&self, l: usize, x: &Rows, h: &SparseHierarchy) -> Rows {
        let stage = &self.stages[l];
        let mut x = stage.down.infer(x, &h.down[l]);
        for block in &stage.blocks {
            x = block.infer(&x, &h.submanifold[l + 1]);
        }
        x
    }
}

pub fn residual_stack(
    inputs: usize,
    outputs: usize,
    count: usize,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Vec<ResidualBlock> {
    (0..count.max(1))
        .map(|i| ResidualBlock::new(if i == 0 { inputs } else { outputs }, outputs, rng, device))
        .collect()
}

/// Per-channel weights for one level from its nearest condition feature, the offset to that
/// condition voxel and the timestep: `w = out(LeakyReLU(cond(c) + offset(δ) + time(τ)))`,
/// multiplied into the features. `cond(c)` runs on the few condition voxels before the
/// gather, which equals LiDiff's concatenation MLP; the offset tells each voxel where it is
/// relative to the condition feature it reads (LiDiff leaves that to absolute coordinates).
#[derive(Module, Debug)]
pub struct Modulation {
    pub condition: Dense,
    pub offset: Dense,
    pub timestep: Dense,
    pub out: Dense,
}

impl Modulation {
    fn new(
        condition_channels: usize,
        timestep_channels: usize,
        channels: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let hidden = condition_channels;
        // Start near identity (weights ≈ 1) so the untrained UNet passes features through.
        let out = Dense {
            weight: normal_param(
                [hidden, channels],
                0.3 / (hidden as f32).sqrt(),
                rng,
                device,
            ),
            bias: constant_param([channels], 1.0, device),
        };
        Self {
            condition: Dense::new(condition_channels, hidden, rng, device),
            offset: Dense::new(3, hidden, rng, device),
            timestep: Dense::new(timestep_channels, hidden, rng, device),
            out,
        }
    }

    fn forward(
        &self,
        x: Tensor<2>,
        condition: &Condition,
        (rows, offsets): (Tensor<1, Int>, Tensor<2>),
        timestep: Tensor<2>,
    ) -> Tensor<2> {
        let c = self
            .condition
            .forward(condition.features.clone())
            .select(0, rows);
        let t = self.timestep.forward(timestep);
        let d = self.offset.forward(offsets);
        let weights = self.out.forward(leaky_relu(c + d + t, 0.1));
        x * weights
    }

    /// The inference path, in place: `condition` holds the condition features, `rows` and
    /// `offsets` each voxel's nearest condition row and offset, `tau` the timestep features.
    fn infer(&self, x: &mut Rows, condition: &Rows, rows: &[usize], offsets: &[f32], tau: &Rows) {
        let c = self.condition.infer(condition);
        let t = self.timestep.infer(tau);
        let mut h = self.offset.infer(&Rows::new(offsets.to_vec(), 3));
        let width = h.cols;
        h.values
            .par_chunks_mut(TILE * width)
            .zip(rows.par_chunks(TILE))
            .for_each(|(hidden, rows)| {
                elementwise::leaky_sum_rows(hidden, rows, &c.values, &t.values[..width], 0.1)
            });
        let weights = self.out.infer(&h);
        x.values
            .par_chunks_mut(4096)
            .zip(weights.values.par_chunks(4096))
            .for_each(|(x, w)| elementwise::multiply(x, w));
    }
}

/// The denoising UNet: `forward(x_t, timestep, condition) → ε̂`.
#[derive(Module, Debug)]
pub struct Denoiser {
    pub encoder: SparseEncoder,
    pub up: Vec<UpStage>,
    pub modulations: Vec<Modulation>,
    pub timestep_hidden: Dense,
    pub timestep_out: Dense,
    pub head_hidden: Dense,
    pub head_out: Dense,
}

impl Denoiser {
    pub fn new(config: &ModelConfig, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        let c = &config.channels;
        let k = config.stages();
        let encoder = SparseEncoder::new(config, rng, device);
        let up = (0..k)
            .map(|j| UpStage {
                up: ResampleBlock::new(c[k + j], c[k + 1 + j], rng, device),
                blocks: residual_stack(
                    c[k + 1 + j] + c[k - 1 - j],
                    c[k + 1 + j],
                    config.residual_blocks,
                    rng,
                    device,
                ),
            })
            .collect();
        let dt = config.timestep_embedding;
        let cc = config.condition_channels();
        let modulations = (0..2 * k)
            .map(|i| Modulation::new(cc, dt, c[i], rng, device))
            .collect();
        Self {
            encoder,
            up,
            modulations,
            timestep_hidden: Dense::new(dt, dt, rng, device),
            timestep_out: Dense::new(dt, dt, rng, device),
            head_hidden: Dense::new(c[2 * k] + 6, config.head_hidden, rng, device),
            head_out: Dense::new(config.head_hidden, 3, rng, device),
        }
    }

    /// ε̂ `[points, 3]` for the noisy cloud `x_t` at `timestep`.
    pub fn forward(
        &self,
        x_t: &[Point],
        timestep: usize,
        condition: &Condition,
        config: &ModelConfig,
    ) -> Result<Tensor<2>> {
        let device = condition.features.device();
        let h = SparseHierarchy::new(x_t, config, &device)?;
        Ok(self.forward_hierarchy(&h, timestep, condition, config))
    }

    /// [`forward`](Self::forward) on a prepared hierarchy.
    pub fn forward_hierarchy(
        &self,
        h: &SparseHierarchy,
        timestep: usize,
        condition: &Condition,
        config: &ModelConfig,
    ) -> Tensor<2> {
        let device = condition.features.device();
        if uses_inference_path(&condition.features, &self.head_out.weight.val()) {
            return self
                .infer_hierarchy(h, timestep, condition, config)
                .into_tensor(&device);
        }
        let k = config.stages();
        let embedding = timestep_embedding(timestep, config.timestep_embedding, &device);
        let tau = self
            .timestep_out
            .forward(leaky_relu(self.timestep_hidden.forward(embedding), 0.1));
        let rows: Vec<(Tensor<1, Int>, Tensor<2>)> = h
            .centers
            .iter()
            .map(|c| condition.nearest_rows(c, &device))
            .collect();

        let mut x = self.encoder.forward_stem(h);
        let mut skips = Vec::with_capacity(k);
        for (l, (modulation, level_rows)) in self.modulations.iter().zip(&rows).take(k).enumerate()
        {
            skips.push(x.clone());
            x = modulation.forward(x, condition, level_rows.clone(), tau.clone());
            x = self.encoder.forward_stage(l, x, h);
        }
        for j in 0..k {
            let level = k - j;
            x = self.modulations[k + j].forward(x, condition, rows[level].clone(), tau.clone());
            let stage = &self.up[j];
            x = stage.up.forward_transposed(x, &h.down[level - 1]);
            x = Tensor::cat(vec![x, skips[level - 1].clone()], 1);
            for block in &stage.blocks {
                x = block.forward(x, &h.submanifold[level - 1]);
            }
        }
        let per_point = x.select(0, h.point_voxel.clone());
        let scan_offsets = condition.scan_offsets(&h.cloud, &device);
        let head_input = Tensor::cat(vec![per_point, h.point_offsets.clone(), scan_offsets], 1);
        self.head_out
            .forward(leaky_relu(self.head_hidden.forward(head_input), 0.1))
    }
}

impl Denoiser {
    /// The inference path of [`forward_hierarchy`](Self::forward_hierarchy): the same layers in
    /// the same order on plain rows.
    pub fn infer_hierarchy(
        &self,
        h: &SparseHierarchy,
        timestep: usize,
        condition: &Condition,
        config: &ModelConfig,
    ) -> Rows {
        let k = config.stages();
        let embedding = Rows::new(
            timestep_values(timestep, config.timestep_embedding),
            config.timestep_embedding,
        );
        let mut hidden = self.timestep_hidden.infer(&embedding);
        hidden.leaky_relu(0.1);
        let tau = self.timestep_out.infer(&hidden);
        let condition_features = Rows::from_tensor(condition.features.clone());
        let rows = condition.nearest_levels(h);
        let modulate = |i: usize, level: usize, x: &mut Rows| {
            let (r, o) = &rows[level];
            self.modulations[i].infer(x, &condition_features, r, o, &tau);
        };

        let mut x = self
            .encoder
            .infer_stem(&Rows::from_tensor(h.features.clone()), h);
        let mut skips = Vec::with_capacity(k);
        for l in 0..k {
            skips.push(x.clone());
            modulate(l, l, &mut x);
            x = self.encoder.infer_stage(l, &x, h);
        }
        for j in 0..k {
            let level = k - j;
            modulate(k + j, level, &mut x);
            let stage = &self.up[j];
            let up = stage.up.infer_transposed(&x, &h.down[level - 1]);
            x = Rows::concat_cols(&[&up, &skips[level - 1]]);
            for block in &stage.blocks {
                x = block.infer(&x, &h.submanifold[level - 1]);
            }
        }
        let per_point = x.select(&h.point_voxels);
        let point_offsets = Rows::from_tensor(h.point_offsets.clone());
        let scan_offsets = Rows::new(condition.scan_offset_values(&h.cloud), 3);
        let head_input = Rows::concat_cols(&[&per_point, &point_offsets, &scan_offsets]);
        let mut hidden = self.head_hidden.infer(&head_input);
        hidden.leaky_relu(0.1);
        self.head_out.infer(&hidden)
    }
}

/// The sinusoidal embedding `[sin(τ f_i), cos(τ f_i)]`, `f_i = 10000^(−i/(half−1))`, as `[1, dim]`.
pub fn timestep_embedding(timestep: usize, dim: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(
        TensorData::new(timestep_values(timestep, dim), [1, dim]),
        device,
    )
}

/// The values of [`timestep_embedding`].
fn timestep_values(timestep: usize, dim: usize) -> Vec<f32> {
    let half = dim / 2;
    let scale = (10_000f64).ln() / (half.max(2) - 1) as f64;
    let mut values = vec![0.0f32; dim];
    for i in 0..half {
        let angle = timestep as f64 * (-(i as f64) * scale).exp();
        values[i] = angle.sin() as f32;
        values[half + i] = angle.cos() as f32;
    }
    values
}

/// The whole network: condition encoder plus denoiser. Kept as two modules so distillation can
/// freeze the encoder and copy the denoiser.
#[derive(Module, Debug)]
pub struct DiffusionNetwork {
    pub condition_encoder: ConditionEncoder,
    pub denoiser: Denoiser,
}

impl DiffusionNetwork {
    /// A freshly initialised network; the same seed gives the same weights.
    pub fn new(config: &ModelConfig, seed: u64, device: &Device) -> Result<Self> {
        use rand::SeedableRng;
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Ok(Self {
            condition_encoder: ConditionEncoder::new(config, &mut rng, device),
            denoiser: Denoiser::new(config, &mut rng, device),
        })
    }
}

#[cfg(test)]
mod tests;
