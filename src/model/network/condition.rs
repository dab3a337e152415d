//! The condition: the input scan encoded to coarse voxel features, and the nearest-voxel
//! lookup that hands each noisy point the feature and offset of the scan around it.

use std::sync::Arc;

use burn::module::Module;
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::error::Result;
use crate::geometry::Point;
use crate::spatial::KdTree;

use super::cpu::Rows;
use super::hierarchy::SparseHierarchy;
use super::sparse_conv::uses_inference_path;
use super::unet::SparseEncoder;
use super::voxels::index_tensor;
use crate::model::config::ModelConfig;

/// The encoded input scan: features of its coarsest voxels and where they are.
#[derive(Debug, Clone)]
pub struct Condition {
    /// `[voxels, condition_channels]`.
    pub features: Tensor<2>,
    /// The condition voxels' mean positions; `None` for the dropped condition.
    pub centers: Option<Arc<KdTree>>,
    /// The scan points themselves; `None` for the dropped condition.
    pub points: Option<Arc<KdTree>>,
    /// Edge of the condition voxels, metres: the unit of the offsets handed to the network.
    pub cell: f32,
}

/// Offsets to the condition are divided by the condition voxel edge and clipped to this.
const OFFSET_CLIP: f32 = 4.0;

impl Condition {
    /// The dropped condition of classifier-free guidance: one all-zero feature vector that every
    /// voxel reads, and zero offsets.
    pub fn unconditional(config: &ModelConfig, device: &Device) -> Self {
        Self {
            features: Tensor::zeros([1, config.condition_channels()], device),
            centers: None,
            points: None,
            cell: condition_cell(config),
        }
    }

    /// For each query, the row of its nearest condition voxel and the offset from that voxel's
    /// centre to the query (in condition voxels, clipped), as `([n], [n, 3])`.
    pub fn nearest_rows(&self, queries: &[Point], device: &Device) -> (Tensor<1, Int>, Tensor<2>) {
        let Some(index) = &self.centers else {
            return (
                index_tensor(&vec![0; queries.len()], device),
                Tensor::zeros([queries.len(), 3], device),
            );
        };
        let (rows, offsets) = nearest_with_offsets(index, queries, self.cell);
        (index_tensor(&rows, device), offsets_tensor(offsets, device))
    }

    /// [`nearest_rows`](Self::nearest_rows) on the CPU: rows and `[n, 3]` offsets.
    pub fn nearest(&self, queries: &[Point]) -> (Vec<usize>, Vec<f32>) {
        match &self.centers {
            Some(index) => nearest_with_offsets(index, queries, self.cell),
            None => (vec![0; queries.len()], vec![0.0; queries.len() * 3]),
        }
    }

    /// [`scan_offsets`](Self::scan_offsets) on the CPU, `[n, 3]` row-major.
    pub fn scan_offset_values(&self, queries: &[Point]) -> Vec<f32> {
        match &self.points {
            Some(index) => nearest_with_offsets(index, queries, self.cell).1,
            None => vec![0.0; queries.len() * 3],
        }
    }

    /// For each query, the offset from its nearest scan point, `[n, 3]` (zeros without a
    /// condition). At high noise it points away from the nearest observed surface.
    pub fn scan_offsets(&self, queries: &[Point], device: &Device) -> Tensor<2> {
        match &self.points {
            Some(index) => {
                offsets_tensor(nearest_with_offsets(index, queries, self.cell).1, device)
            }
            None => Tensor::zeros([queries.len(), 3], device),
        }
    }
}

/// Edge of the coarsest voxels (the condition encoder's output), metres.
pub fn condition_cell(config: &ModelConfig) -> f32 {
    config.voxel_size * (1u32 << config.stages()) as f32
}

fn nearest_with_offsets(index: &KdTree, queries: &[Point], cell: f32) -> (Vec<usize>, Vec<f32>) {
    let found: Vec<(usize, [f32; 3])> = queries
        .par_iter()
        .map(|&q| {
            let row = index.nearest(q).map_or(0, |n| n.index);
            let c = index.points().get(row).copied().unwrap_or([0.0; 3]);
            let offset = [0, 1, 2].map(|a| ((q[a] - c[a]) / cell).clamp(-OFFSET_CLIP, OFFSET_CLIP));
            (row, offset)
        })
        .collect();
    let rows = found.iter().map(|f| f.0).collect();
    let offsets = found.iter().flat_map(|f| f.1).collect();
    (rows, offsets)
}

fn offsets_tensor(offsets: Vec<f32>, device: &Device) -> Tensor<2> {
    let n = offsets.len() / 3;
    Tensor::from_data(TensorData::new(offsets, [n, 3]), device)
}

/// Encodes the input scan to features at stride `2^stages`, for the nearest-voxel lookup.
#[derive(Module, Debug)]
pub struct ConditionEncoder {
    pub backbone: SparseEncoder,
}

impl ConditionEncoder {
    pub fn new(config: &ModelConfig, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        Self {
            backbone: SparseEncoder::new(config, rng, device),
        }
    }

    /// Encodes the (already cropped and sampled) scan.
    pub fn encode(
        &self,
        scan: &[Point],
        config: &ModelConfig,
        device: &Device,
    ) -> Result<Condition> {
        let h = SparseHierarchy::new(scan, config, device)?;
        let features = if uses_inference_path(&h.features, &self.backbone.stem[0].conv.weight.val())
        {
            let mut x = self
                .backbone
                .infer_stem(&Rows::from_tensor(h.features.clone()), &h);
            for l in 0..config.stages() {
                x = self.backbone.infer_stage(l, &x, &h);
            }
            x.into_tensor(device)
        } else {
            let mut x = self.backbone.forward_stem(&h);
            for l in 0..config.stages() {
                x = self.backbone.forward_stage(l, x, &h);
            }
            x
        };
        Ok(Condition {
            features,
            centers: Some(Arc::new(KdTree::new(&h.centers[config.stages()]))),
            points: Some(Arc::new(KdTree::new(scan))),
            cell: condition_cell(config),
        })
    }
}
