//! The refiner: LiDiff's last stage, which turns the diffusion model's coarse completion into the
//! dense scene. A plain sparse UNet (the denoiser's building blocks, without timestep or
//! condition modulation) reads the coarse cloud and predicts `upsampling` (6) offsets per point,
//! each bounded by `offset_bound · tanh`, so 25,000 coarse points become 150,000.
//!
//! Unlike LiDiff's refiner, ours also sees the scan it completes: every coarse point gets the
//! offset to its nearest scan point (per point in the head, and averaged per voxel in the
//! input features). The scan's points lie on the surfaces to within the sensor's noise, while
//! the coarse completion scatters ±0.2 m around them; the offset lets the network pull points
//! onto the observed surfaces and leave the hallucinated ones to the learned prior. It is an
//! option of the configuration (`scan_context`), so the plain LiDiff refiner is one flag away.

use std::path::Path;

use burn::module::Module;
use burn::tensor::activation::leaky_relu;
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::model::Loadable;
use crate::model::config::Preset;

use super::checkpoint::{TrainingState, load_weights, sidecar_path, weights_to_bytes};
use super::network::{Dense, ResampleBlock, constant_param, normal_param};
use super::network::{INPUT_FEATURES, SparseEncoder, SparseHierarchy, UpStage, residual_stack};
use super::preprocess::crop;
use super::tensor_values;
use crate::spatial::KdTree;

/// Tag of a refiner's sidecar, so a diffusion model's sidecar is refused with a clear message.
pub const REFINER_FORMAT: &str = "lidar-mcap-refiner/1";

/// Extra input features per voxel from the scan: the mean offset of its points to their
/// nearest scan point (3, in voxels, clipped) and the mean length of those offsets (1).
pub const SCAN_FEATURES: usize = 4;

/// Offsets to the scan are measured in voxels and clipped to this many.
const SCAN_OFFSET_CLIP: f32 = 4.0;

/// Sizes of a refiner. `channels` follows [`super::ModelConfig::channels`]: the stem, one width
/// per down stage, one per up stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefinerConfig {
    /// The preset this configuration started from.
    pub preset: Preset,
    /// Edge of the finest voxels, metres.
    pub voxel_size: f32,
    pub channels: Vec<usize>,
    pub residual_blocks: usize,
    /// Hidden width of the per-point head.
    pub head_hidden: usize,
    /// Output points per input point (LiDiff: 6).
    pub upsampling: usize,
    /// Largest offset of an output point from its input point along each axis, metres
    /// (LiDiff: 1 m, through tanh).
    pub offset_bound: f32,
    /// Whether the refiner reads the scan (see the module docs).
    pub scan_context: bool,
    /// Scan points closer than this are the ego vehicle and are not used, metres.
    pub min_range: f32,
    /// Scan and ground-truth points farther than this are not used, metres.
    pub max_range: f32,
    /// Scan and ground-truth points below this height are not used, metres.
    pub min_z: f32,
    /// Points of a scan given to the refiner in place of a coarse completion (farthest-point
    /// sampled; `complete --no-diffusion` and the scan part of the default input). Absent in
    /// older sidecars, which means 25,000.
    #[serde(default = "default_coarse_points")]
    pub coarse_points: usize,
}

fn default_coarse_points() -> usize {
    25_000
}

impl RefinerConfig {
    /// The named preset, beside the diffusion model's of the same name.
    pub fn preset(preset: Preset) -> Self {
        let base = RefinerConfig {
            preset,
            voxel_size: 0.1,
            channels: vec![16, 24, 32, 48, 32, 24, 16],
            residual_blocks: 1,
            head_hidden: 32,
            upsampling: 6,
            offset_bound: 1.0,
            scan_context: true,
            min_range: 3.5,
            max_range: 50.0,
            min_z: -4.0,
            coarse_points: 25_000,
        };
        match preset {
            Preset::Tiny => RefinerConfig {
                voxel_size: 0.2,
                coarse_points: 2_048,
                channels: vec![8, 12, 16, 12, 12],
                head_hidden: 16,
                ..base
            },
            Preset::Lite => base,
            Preset::Lidiff => RefinerConfig {
                voxel_size: 0.05,
                channels: vec![32, 32, 64, 128, 256, 256, 128, 96, 96],
                residual_blocks: 2,
                head_hidden: 20,
                coarse_points: 180_000,
                ..base
            },
        }
    }

    pub fn stages(&self) -> usize {
        self.channels.len() / 2
    }

    fn input_features(&self) -> usize {
        INPUT_FEATURES + if self.scan_context { SCAN_FEATURES } else { 0 }
    }

    pub fn validate(&self) -> Result<()> {
        let fail = |message: String| Err(Error::invalid(format!("refiner config: {message}")));
        if self.channels.len() < 3 || self.channels.len().is_multiple_of(2) {
            return fail(format!(
                "channels needs 2 * stages + 1 >= 3 entries, got {}",
                self.channels.len()
            ));
        }
        if self.coarse_points == 0 || self.coarse_points > super::config::MAX_POINTS {
            return fail(format!(
                "coarse_points must be in 1..={}, got {}",
                super::config::MAX_POINTS,
                self.coarse_points
            ));
        }
        if self.channels.contains(&0) || self.head_hidden == 0 || self.upsampling == 0 {
            return fail("channels, head_hidden and upsampling must be positive".into());
        }
        use super::config::{MAX_BLOCKS, MAX_STAGES, MAX_WIDTH};
        if self.channels.len() > 2 * MAX_STAGES + 1
            || self.channels.iter().any(|&c| c > MAX_WIDTH)
            || self.head_hidden > MAX_WIDTH
            || self.residual_blocks > MAX_BLOCKS
            || self.upsampling > 64
        {
            return fail(format!(
                "sizes beyond any refiner this tool runs (at most {MAX_STAGES} stages, width {MAX_WIDTH}, {MAX_BLOCKS} residual blocks, 64× upsampling)"
            ));
        }
        if !(self.voxel_size.is_finite() && self.voxel_size > 0.0) {
            return fail(format!(
                "voxel_size must be positive, got {}",
                self.voxel_size
            ));
        }
        if !(self.offset_bound.is_finite() && self.offset_bound > 0.0) {
            return fail(format!(
                "offset_bound must be positive, got {}",
                self.offset_bound
            ));
        }
        if !(self.min_range >= 0.0 && self.min_range < self.max_range) {
            return fail(format!(
                "need 0 <= min_range < max_range, got {} and {}",
                self.min_range, self.max_range
            ));
        }
        Ok(())
    }

    /// Scan points the refiner reads: `min_range < range < max_range`, `z > min_z`, finite.
    pub fn crop_scan(&self, scan: &[Point]) -> Vec<Point> {
        crop(scan, Some(self.min_range), self.max_range, self.min_z)
    }

    /// Ground truth the refiner is trained on: `range < max_range`, `z > min_z`, finite.
    pub fn crop_ground_truth(&self, ground_truth: &[Point]) -> Vec<Point> {
        crop(ground_truth, None, self.max_range, self.min_z)
    }
}

/// The refiner's JSON sidecar (`X.json` beside `X.safetensors`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefinerSidecar {
    pub format: String,
    pub config: RefinerConfig,
    #[serde(default)]
    pub training: Option<TrainingState>,
    /// The `complete` flags whose input the refiner was trained on
    /// ([`crate::model::pipeline::RefinerInput::flags`]): a refiner fine-tuned on one input
    /// refines another worse, and `complete` says so. Absent in sidecars that predate it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trained_on: Option<String>,
}

impl RefinerSidecar {
    pub fn new(config: RefinerConfig, training: Option<TrainingState>) -> Self {
        Self {
            format: REFINER_FORMAT.to_string(),
            config,
            training,
            trained_on: None,
        }
    }

    pub fn parse(json: &str, path: &Path) -> Result<Self> {
        let sidecar: Self = serde_json::from_str(json)
            .map_err(|e| Error::format(path, format!("refiner sidecar: {e}")))?;
        if sidecar.format != REFINER_FORMAT {
            return Err(Error::format(
                path,
                format!(
                    "sidecar format {:?} is not a refiner's ({REFINER_FORMAT:?})",
                    sidecar.format
                ),
            ));
        }
        sidecar.config.validate()?;
        Ok(sidecar)
    }

    pub fn read(weights: &Path) -> Result<Self> {
        let path = sidecar_path(weights);
        let json = crate::input::read_text(&path, "sidecar")?;
        Self::parse(&json, &path)
    }
}

/// The network's input for one coarse cloud: its voxel hierarchy and scan context.
pub struct RefinerInput {
    pub hierarchy: SparseHierarchy,
    /// `[voxels, input features]`.
    pub features: Tensor<2>,
    /// `[points, 3]` offset of each point from its nearest scan point, in voxels, clipped
    /// (zeros without scan context).
    pub scan_offsets: Tensor<2>,
    /// `[points, 3]` the coarse points.
    pub points: Tensor<2>,
}

impl RefinerInput {
    /// `scan` is the cropped scan and `scan_tree` its k-d tree; both are ignored without scan
    /// context.
    pub fn new(
        coarse: &[Point],
        scan: &[Point],
        scan_tree: &KdTree,
        config: &RefinerConfig,
        device: &Device,
    ) -> Result<Self> {
        let hierarchy = SparseHierarchy::build(
            coarse,
            config.voxel_size,
            config.stages(),
            config.max_range,
            device,
        )?;
        let n = coarse.len();
        let mut features = hierarchy.features.clone();
        let mut offsets = vec![0.0f32; n * 3];
        if config.scan_context {
            if scan.is_empty() {
                return Err(Error::invalid(format!(
                    "scan has no points between {} and {} m above z = {} for the refiner",
                    config.min_range, config.max_range, config.min_z
                )));
            }
            for (i, found) in scan_tree.nearest_all(coarse).into_iter().enumerate() {
                let s = found.map_or(coarse[i], |f| scan[f.index]);
                for a in 0..3 {
                    offsets[i * 3 + a] = ((coarse[i][a] - s[a]) / config.voxel_size)
                        .clamp(-SCAN_OFFSET_CLIP, SCAN_OFFSET_CLIP);
                }
            }
            let voxels = hierarchy.voxels[0];
            let mut sums = vec![[0.0f32; SCAN_FEATURES]; voxels];
            let mut counts = vec![0u32; voxels];
            for (i, &v) in hierarchy.point_voxels.iter().enumerate() {
                let d = &offsets[i * 3..i * 3 + 3];
                for a in 0..3 {
                    sums[v][a] += d[a];
                }
                sums[v][3] += (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() / SCAN_OFFSET_CLIP;
                counts[v] += 1;
            }
            let context: Vec<f32> = sums
                .iter()
                .zip(&counts)
                .flat_map(|(s, &c)| s.map(|v| v / c.max(1) as f32))
                .collect();
            let context =
                Tensor::from_data(TensorData::new(context, [voxels, SCAN_FEATURES]), device);
            features = Tensor::cat(vec![features, context], 1);
        }
        let flat: Vec<f32> = coarse.iter().flatten().copied().collect();
        Ok(Self {
            hierarchy,
            features,
            scan_offsets: Tensor::from_data(TensorData::new(offsets, [n, 3]), device),
            points: Tensor::from_data(TensorData::new(flat, [n, 3]), device),
        })
    }
}

/// The refinement UNet.
#[derive(Module, Debug)]
pub struct RefinerNetwork {
    pub encoder: SparseEncoder,
    pub up: Vec<UpStage>,
    pub head_hidden: Dense,
    pub head_out: Dense,
}

impl RefinerNetwork {
    /// A freshly initialised refiner; the same seed gives the same weights. The last layer
    /// starts near zero, so an untrained refiner returns each coarse point six times.
    pub fn new(config: &RefinerConfig, seed: u64, device: &Device) -> Result<Self> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let c = &config.channels;
        let k = config.stages();
        let encoder = SparseEncoder::with_inputs(
            config.input_features(),
            c,
            config.residual_blocks,
            &mut rng,
            device,
        );
        let up = (0..k)
            .map(|j| UpStage {
                up: ResampleBlock::new(c[k + j], c[k + 1 + j], &mut rng, device),
                blocks: residual_stack(
                    c[k + 1 + j] + c[k - 1 - j],
                    c[k + 1 + j],
                    config.residual_blocks,
                    &mut rng,
                    device,
                ),
            })
            .collect();
        let head_hidden = Dense::new(c[2 * k] + 6, config.head_hidden, &mut rng, device);
        let outputs = 3 * config.upsampling;
        let head_out = Dense {
            weight: normal_param(
                [config.head_hidden, outputs],
                1e-3 / (config.head_hidden as f32).sqrt(),
                &mut rng,
                device,
            ),
            bias: constant_param([outputs], 0.0, device),
        };
        Ok(Self {
            encoder,
            up,
            head_hidden,
            head_out,
        })
    }

    /// The bounded offsets `[points, 3 · upsampling]`: child `k` of point `i` is
    /// `points[i] + offsets[i, 3k..3k + 3]`.
    pub fn offsets(&self, input: &RefinerInput, config: &RefinerConfig) -> Tensor<2> {
        let h = &input.hierarchy;
        let k = config.stages();
        let mut x = self.encoder.forward_stem_on(input.features.clone(), h);
        let mut skips = Vec::with_capacity(k);
        for l in 0..k {
            skips.push(x.clone());
            x = self.encoder.forward_stage(l, x, h);
        }
        for (j, stage) in self.up.iter().enumerate() {
            let level = k - j;
            x = stage.up.forward_transposed(x, &h.down[level - 1]);
            x = Tensor::cat(vec![x, skips[level - 1].clone()], 1);
            for block in &stage.blocks {
                x = block.forward(x, &h.submanifold[level - 1]);
            }
        }
        let per_point = x.select(0, h.point_voxel.clone());
        let head_input = Tensor::cat(
            vec![
                per_point,
                h.point_offsets.clone(),
                input.scan_offsets.clone(),
            ],
            1,
        );
        let raw = self
            .head_out
            .forward(leaky_relu(self.head_hidden.forward(head_input), 0.1));
        raw.tanh() * config.offset_bound
    }

    /// The refined points `[points · upsampling, 3]`, the children of point `i` at rows
    /// `i · upsampling ..`.
    pub fn forward(&self, input: &RefinerInput, config: &RefinerConfig) -> Tensor<2> {
        let offsets = self.offsets(input, config);
        let [n, width] = offsets.dims();
        let repeated = Tensor::cat(vec![input.points.clone(); config.upsampling], 1);
        debug_assert_eq!(repeated.dims(), [n, width]);
        (repeated + offsets).reshape([n * config.upsampling, 3])
    }
}

/// A trained refiner for inference (no autodiff).
#[derive(Debug, Clone)]
pub struct RefinerModel {
    network: RefinerNetwork,
    sidecar: RefinerSidecar,
    device: Device,
}

impl Loadable for RefinerModel {
    fn from_file_bytes(path: &Path, weights: &[u8]) -> Result<Self> {
        let sidecar = RefinerSidecar::read(path)?;
        Self::from_sidecar(weights, sidecar).map_err(|e| Error::format(path, e.to_string()))
    }

    fn from_bytes(weights: &[u8], sidecar_json: &str) -> Result<Self> {
        let sidecar = RefinerSidecar::parse(sidecar_json, Path::new("<embedded refiner sidecar>"))?;
        Self::from_sidecar(weights, sidecar)
    }
}

impl RefinerModel {
    fn from_sidecar(weights: &[u8], sidecar: RefinerSidecar) -> Result<Self> {
        let device = Device::flex();
        let mut network = RefinerNetwork::new(&sidecar.config, 0, &device)?;
        load_weights(&mut network, weights, sidecar.config.preset.name())?;
        Ok(Self::from_parts(network, sidecar, device))
    }

    /// Wraps a network (moved off autodiff if it was on it).
    pub fn from_parts(network: RefinerNetwork, sidecar: RefinerSidecar, device: Device) -> Self {
        Self {
            network: network.valid(),
            sidecar,
            device: device.without_autodiff(),
        }
    }

    pub fn config(&self) -> &RefinerConfig {
        &self.sidecar.config
    }

    pub fn sidecar(&self) -> &RefinerSidecar {
        &self.sidecar
    }

    pub fn network(&self) -> &RefinerNetwork {
        &self.network
    }

    /// SafeTensors bytes of the weights.
    pub fn weights(&self) -> Result<Vec<u8>> {
        weights_to_bytes(&self.network)
    }

    /// Refines a coarse completion of `scan` (both in the sensor frame; the scan is cropped
    /// here) into `upsampling` points per coarse point.
    pub fn refine(&self, coarse: &[Point], scan: &[Point]) -> Result<Vec<Point>> {
        let config = self.config();
        let scan = if config.scan_context {
            config.crop_scan(scan)
        } else {
            Vec::new()
        };
        let tree = KdTree::new(&scan);
        let input = RefinerInput::new(coarse, &scan, &tree, config, &self.device)?;
        let values = tensor_values(self.network.forward(&input, config))?;
        Ok(values.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::synthetic::synthetic_pair;

    #[test]
    fn presets_are_valid_and_upsample_six_times() {
        for preset in Preset::ALL {
            let config = RefinerConfig::preset(preset);
            config.validate().unwrap();
            assert_eq!((config.preset, config.upsampling), (preset, 6));
        }
    }

    #[test]
    fn offsets_stay_within_the_bound_even_for_huge_weights() {
        let mut config = RefinerConfig::preset(Preset::Tiny);
        config.offset_bound = 0.3;
        let device = Device::flex();
        let pair = synthetic_pair(3, 10.0, 0.2, 16);
        let mut network = RefinerNetwork::new(&config, 1, &device).unwrap();
        // Saturate the head: offsets must still be bounded by tanh.
        network.head_out.weight = network.head_out.weight.map(|w| w * 1e4);
        let scan = config.crop_scan(&pair.scan);
        let tree = KdTree::new(&scan);
        let input = RefinerInput::new(&pair.ground_truth, &scan, &tree, &config, &device).unwrap();
        let offsets = tensor_values(network.offsets(&input, &config)).unwrap();
        assert_eq!(offsets.len(), pair.ground_truth.len() * 18);
        let max = offsets.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(max <= 0.3 + 1e-6, "{max}");
        assert!(max > 0.29, "saturated offsets reach the bound: {max}");
        let refined = tensor_values(network.forward(&input, &config)).unwrap();
        for (i, child) in refined.chunks_exact(3).enumerate() {
            let parent = pair.ground_truth[i / 6];
            for a in 0..3 {
                assert!((child[a] - parent[a]).abs() <= 0.3 + 1e-4);
            }
        }
    }

    #[test]
    fn an_untrained_refiner_returns_each_point_six_times_nearly_unchanged() {
        let config = RefinerConfig::preset(Preset::Tiny);
        let device = Device::flex();
        let pair = synthetic_pair(4, 10.0, 0.2, 16);
        let network = RefinerNetwork::new(&config, 2, &device).unwrap();
        let sidecar = RefinerSidecar::new(config.clone(), None);
        let model = RefinerModel::from_parts(network, sidecar, device);
        let refined = model.refine(&pair.ground_truth, &pair.scan).unwrap();
        assert_eq!(refined.len(), 6 * pair.ground_truth.len());
        let worst = refined
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let p = pair.ground_truth[i / 6];
                (0..3).map(|a| (c[a] - p[a]).abs()).fold(0.0f32, f32::max)
            })
            .fold(0.0f32, f32::max);
        assert!(worst < 0.05, "{worst}");
        // Deterministic, and round-trips through its weights.
        assert_eq!(
            refined,
            model.refine(&pair.ground_truth, &pair.scan).unwrap()
        );
        let json = serde_json::to_string(model.sidecar()).unwrap();
        let reloaded = RefinerModel::from_bytes(&model.weights().unwrap(), &json).unwrap();
        assert_eq!(
            refined,
            reloaded.refine(&pair.ground_truth, &pair.scan).unwrap()
        );
    }
}
