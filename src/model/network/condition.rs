//! The condition: the input scan encoded to coarse voxel features, and the nearest-voxel
//! lookup that hands each noisy point the feature and offset of the scan around it.

use std::sync::Arc;

use burn::module::Module;
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand_chacha::ChaCha8Rng;

use crate::error::Result;
use crate::geometry::Point;
use crate::spatial::NeighbourIndex;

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
    pub centers: Option<Arc<Lookup>>,
    /// The scan points themselves; `None` for the dropped condition.
    pub points: Option<Arc<Lookup>>,
    /// Edge of the condition voxels, metres: the unit of the offsets handed to the network.
    pub cell: f32,
}

/// A cloud the condition looks up nearest points in, and its index.
#[derive(Debug)]
pub struct Lookup {
    cloud: Vec<Point>,
    index: NeighbourIndex,
}

impl Lookup {
    /// Over a non-empty cloud of finite points, which the encoder's hierarchy has checked.
    fn new(cloud: &[Point]) -> Self {
        Self {
            cloud: cloud.to_vec(),
            index: NeighbourIndex::build(cloud),
        }
    }

    /// For each query, the index of its nearest point and the offset from that point to the
    /// query (in condition voxels, clipped). The Morton index answers the ~117,000 queries of
    /// a conditioned forward in a quarter of a k-d tree's time (`bench model --only step`),
    /// because near queries share one traversal; the answers are the same exact nearest points.
    fn nearest_with_offsets(
        &self,
        queries: &[Point],
        order: QueryOrder,
        cell: f32,
    ) -> (Vec<usize>, Vec<f32>) {
        let found = match order {
            QueryOrder::Coherent => self.index.nearest_of_sequence(queries),
            QueryOrder::Any => self.index.nearest_all(queries),
        };
        let rows: Vec<usize> = found.iter().map(|n| n.index).collect();
        let offsets = queries
            .iter()
            .zip(&rows)
            .flat_map(|(q, &row)| {
                let c = self.cloud[row];
                [0, 1, 2].map(|a| ((q[a] - c[a]) / cell).clamp(-OFFSET_CLIP, OFFSET_CLIP))
            })
            .collect();
        (rows, offsets)
    }
}

/// Whether a batch of queries keeps near queries together (a level's voxels, in Morton order)
/// or must be sorted first (the noisy points, in farthest-point order).
#[derive(Debug, Clone, Copy)]
enum QueryOrder {
    Coherent,
    Any,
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
        let (rows, offsets) = index.nearest_with_offsets(queries, QueryOrder::Coherent, self.cell);
        (index_tensor(&rows, device), offsets_tensor(offsets, device))
    }

    /// [`nearest_rows`](Self::nearest_rows) on the CPU: rows and `[n, 3]` offsets.
    pub fn nearest(&self, queries: &[Point]) -> (Vec<usize>, Vec<f32>) {
        match &self.centers {
            Some(index) => index.nearest_with_offsets(queries, QueryOrder::Coherent, self.cell),
            None => (vec![0; queries.len()], vec![0.0; queries.len() * 3]),
        }
    }

    /// [`nearest`](Self::nearest) for the voxel centres of every level of `h`, finest first.
    ///
    /// A coarse voxel with a single child has that child's points, hence its centre, so it
    /// takes the child's answer and only the others are searched: at the scene size most
    /// voxels of the three finer levels hold one child (24,981 → 24,853 → 23,907 voxels),
    /// which leaves about a third of the queries. The answers are the same nearest
    /// condition voxels (at an exact tie of distances the index may pick either, as it may
    /// for another order of queries).
    pub fn nearest_levels(&self, h: &SparseHierarchy) -> Vec<(Vec<usize>, Vec<f32>)> {
        let Some(index) = &self.centers else {
            return h.centers.iter().map(|c| self.nearest(c)).collect();
        };
        let mut levels: Vec<(Vec<usize>, Vec<f32>)> = Vec::with_capacity(h.centers.len());
        levels.push(index.nearest_with_offsets(&h.centers[0], QueryOrder::Coherent, self.cell));
        for (l, down) in h.down.iter().enumerate() {
            let centers = &h.centers[l + 1];
            let only_child = down.only_children();
            let searched: Vec<usize> = (0..centers.len())
                .filter(|&v| only_child[v].is_none())
                .collect();
            let queries: Vec<Point> = searched.iter().map(|&v| centers[v]).collect();
            // A subsequence of the level's Morton order keeps near queries together.
            let (found_rows, found_offsets) =
                index.nearest_with_offsets(&queries, QueryOrder::Coherent, self.cell);
            let (fine_rows, fine_offsets) = &levels[l];
            let mut rows = vec![0usize; centers.len()];
            let mut offsets = vec![0.0f32; centers.len() * 3];
            for (v, child) in only_child.iter().enumerate() {
                if let Some(c) = *child {
                    rows[v] = fine_rows[c];
                    offsets[v * 3..v * 3 + 3].copy_from_slice(&fine_offsets[c * 3..c * 3 + 3]);
                }
            }
            for (k, &v) in searched.iter().enumerate() {
                rows[v] = found_rows[k];
                offsets[v * 3..v * 3 + 3].copy_from_slice(&found_offsets[k * 3..k * 3 + 3]);
            }
            levels.push((rows, offsets));
        }
        levels
    }

    /// [`scan_offsets`](Self::scan_offsets) on the CPU, `[n, 3]` row-major.
    pub fn scan_offset_values(&self, queries: &[Point]) -> Vec<f32> {
        match &self.points {
            Some(index) => {
                index
                    .nearest_with_offsets(queries, QueryOrder::Any, self.cell)
                    .1
            }
            None => vec![0.0; queries.len() * 3],
        }
    }

    /// For each query, the offset from its nearest scan point, `[n, 3]` (zeros without a
    /// condition). At high noise it points away from the nearest observed surface.
    pub fn scan_offsets(&self, queries: &[Point], device: &Device) -> Tensor<2> {
        match &self.points {
            Some(index) => offsets_tensor(
                index
                    .nearest_with_offsets(queries, QueryOrder::Any, self.cell)
                    .1,
                device,
            ),
            None => Tensor::zeros([queries.len(), 3], device),
        }
    }
}

/// Edge of the coarsest voxels (the condition encoder's output), metres.
pub fn condition_cell(config: &ModelConfig) -> f32 {
    config.voxel_size * (1u32 << config.stages()) as f32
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
            centers: Some(Arc::new(Lookup::new(&h.centers[config.stages()]))),
            points: Some(Arc::new(Lookup::new(scan))),
            cell: condition_cell(config),
        })
    }
}
