//! The voxel hierarchy of one cloud: voxels, kernel maps and parent links at every stride the
//! network runs on, built once per cloud and shared by every layer.

use burn::tensor::{Device, Int, Tensor, TensorData};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::geometry::{Point, VoxelKey, voxel_at_point};

use super::voxels::{KernelMap, VoxelSet, index_tensor};
use crate::model::config::ModelConfig;

/// Features of a finest-level voxel: mean position / max range (3), mean position relative to
/// the voxel centre in voxel units (3), and `ln(1 + points)`. The relative terms carry the
/// local geometry that absolute coordinates at metre scale would drown.
pub const INPUT_FEATURES: usize = 7;

/// The voxel hierarchy of one cloud and everything the layers need to run on it.
#[derive(Debug, Clone)]
pub struct SparseHierarchy {
    /// The cloud itself.
    pub cloud: Vec<Point>,
    /// Voxels per level (`stages + 1` levels, finest first).
    pub voxels: Vec<usize>,
    /// Mean point position of each voxel, per level.
    pub centers: Vec<Vec<Point>>,
    /// Submanifold maps per level.
    pub submanifold: Vec<KernelMap>,
    /// Down maps from level `l` to `l + 1`.
    pub down: Vec<KernelMap>,
    /// Finest voxel of each point.
    pub point_voxel: Tensor<1, Int>,
    /// The same, as indices.
    pub point_voxels: Vec<usize>,
    /// `[voxels[0], INPUT_FEATURES]` input features.
    pub features: Tensor<2>,
    /// `[points, 3]` offset of each point from its voxel centre, in voxel units.
    pub point_offsets: Tensor<2>,
}

impl SparseHierarchy {
    /// Builds the inference pairs of every kernel map now, which each map otherwise builds on
    /// its first use in a forward (the denoiser reads them all).
    pub fn build_tap_pairs(&self) {
        for map in &self.submanifold {
            map.tap_pairs();
        }
        for map in &self.down {
            map.tap_pairs();
            map.transposed_tap_pairs();
        }
    }

    pub fn new(points: &[Point], config: &ModelConfig, device: &Device) -> Result<Self> {
        Self::build(
            points,
            config.voxel_size,
            config.stages(),
            config.max_range,
            device,
        )
    }

    /// The hierarchy of `stages + 1` levels on voxels of `voxel_size` metres, with absolute
    /// positions divided by `max_range` in the input features.
    pub fn build(
        points: &[Point],
        voxel_size: f32,
        stages: usize,
        max_range: f32,
        device: &Device,
    ) -> Result<Self> {
        if points.is_empty() {
            return Err(Error::Model(
                "cannot run the network on an empty cloud".into(),
            ));
        }
        if points.iter().any(|p| p.iter().any(|v| !v.is_finite())) {
            return Err(Error::Model("cloud has a non-finite coordinate".into()));
        }
        let vs = voxel_size;
        let keys: Vec<VoxelKey> = points.par_iter().map(|&p| voxel_at_point(p, vs)).collect();
        let (finest, point_voxel) = VoxelSet::from_keys_spatial(&keys);
        let mut levels = vec![finest];
        let mut parents = Vec::new();
        for _ in 0..stages {
            let (coarse, parent_of, slots) = levels[levels.len() - 1].coarsen();
            parents.push((parent_of, slots));
            levels.push(coarse);
        }

        // Mean positions per level, accumulated from the points up.
        let mut sums = vec![[0.0f64; 3]; levels[0].len()];
        let mut counts = vec![0usize; levels[0].len()];
        for (p, &v) in points.iter().zip(&point_voxel) {
            for a in 0..3 {
                sums[v][a] += p[a] as f64;
            }
            counts[v] += 1;
        }
        let finest_counts = counts.clone();
        let mut centers = Vec::with_capacity(levels.len());
        centers.push(mean_positions(&sums, &counts));
        for (l, (parent_of, _)) in parents.iter().enumerate() {
            let mut coarse_sums = vec![[0.0f64; 3]; levels[l + 1].len()];
            let mut coarse_counts = vec![0usize; levels[l + 1].len()];
            for (fine, &parent) in parent_of.iter().enumerate() {
                for a in 0..3 {
                    coarse_sums[parent][a] += sums[fine][a];
                }
                coarse_counts[parent] += counts[fine];
            }
            centers.push(mean_positions(&coarse_sums, &coarse_counts));
            sums = coarse_sums;
            counts = coarse_counts;
        }

        let mut features = Vec::with_capacity(levels[0].len() * INPUT_FEATURES);
        for (v, key) in levels[0].keys.iter().enumerate() {
            let m = centers[0][v];
            features.extend(m.iter().map(|v| v / max_range));
            for a in 0..3 {
                features.push(m[a] / vs - (key[a] as f32 + 0.5));
            }
            features.push((1.0 + finest_counts[v] as f32).ln());
        }
        let mut offsets = Vec::with_capacity(points.len() * 3);
        for (p, key) in points.iter().zip(&keys) {
            for a in 0..3 {
                offsets.push(p[a] / vs - (key[a] as f32 + 0.5));
            }
        }

        let submanifold = levels
            .iter()
            .map(|level| KernelMap::submanifold(level, device))
            .collect();
        let down = parents
            .iter()
            .enumerate()
            .map(|(l, (parent_of, slots))| {
                KernelMap::downsample(parent_of, slots, levels[l + 1].len(), device)
            })
            .collect();
        let n0 = levels[0].len();
        Ok(Self {
            cloud: points.to_vec(),
            voxels: levels.iter().map(VoxelSet::len).collect(),
            centers,
            submanifold,
            down,
            point_voxel: index_tensor(&point_voxel, device),
            point_voxels: point_voxel,
            features: Tensor::from_data(TensorData::new(features, [n0, INPUT_FEATURES]), device),
            point_offsets: Tensor::from_data(TensorData::new(offsets, [points.len(), 3]), device),
        })
    }
}

fn mean_positions(sums: &[[f64; 3]], counts: &[usize]) -> Vec<Point> {
    sums.iter()
        .zip(counts)
        .map(|(s, &c)| {
            let c = c.max(1) as f64;
            [(s[0] / c) as f32, (s[1] / c) as f32, (s[2] / c) as f32]
        })
        .collect()
}
