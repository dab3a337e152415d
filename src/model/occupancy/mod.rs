//! The occupancy stage: where, beyond the reach of the diffusion, the scene holds surfaces the
//! sensor did not see, and points placed there.
//!
//! LiDiff's diffusion starts every point at a scan point with unit noise, so its fill reaches
//! 1–2 m from the scan (docs/far-fill.md); a road behind a parked car, a facade behind a tree,
//! the far side of a car stay empty. This stage looks at the scan from above: a small network
//! reads each 0.4 m cell's column of scan points, how much of its surroundings the scan
//! occupies at five scales, and how far the cell lies behind the first return in its
//! direction, and gives each 0.4 m slice of the column the probability that the ground truth
//! holds a point there and the height of those points. Where the probability passes the
//! threshold and the completion has no point within the clearance, four points (a 2 × 2 grid
//! over the cell) are added at that height.
//!
//! The same probabilities also remove completed points where the network is sure the scene is
//! empty and the scan has no return nearby (the prune, in `fill.rs`, before the fill).
//!
//! It runs after the refiner, on the refined scene, so nothing it adds is moved or thinned by
//! the stages before; `complete --no-occupancy` leaves it out, and `--no-diffusion` (the named
//! baseline, the refiner on the scan alone) never runs it.

pub mod features;
mod fill;

use std::path::Path;

use burn::module::Module;
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::model::Loadable;
use crate::model::checkpoint::{TrainingState, load_weights, sidecar_path, weights_to_bytes};
use crate::model::network::sparse_conv::Dense;
use crate::model::tensor_values;

use features::Grid;
pub use features::{CellFeatures, cell_features, cell_targets, crop_cells};
use fill::fill_points;
pub use fill::{FillSettings, candidate_points, prune};

/// The most hidden units and azimuth bins a sidecar may ask for.
const MAX_HIDDEN: usize = 4096;
const MAX_AZIMUTH_BINS: usize = 1 << 16;

/// The most per-slice grid values a scan's features may take (2^27 f32: 512 MiB; the default
/// grid takes 8.75 million), so that a wrong sidecar is an error, not an allocation failure.
const MAX_GRID_VALUES: usize = 1 << 27;

/// Tag of every occupancy sidecar.
pub const OCCUPANCY_FORMAT: &str = "lidar-mcap-occupancy/1";

/// The grid and network of the occupancy stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OccupancyConfig {
    /// Half the grid's side and the crop's radius, metres (`map`'s default crop).
    pub radius: f32,
    /// Cell side, metres.
    pub cell: f32,
    /// The crop's tiles, metres: only cells in a tile holding a scan point are predicted, as
    /// `map` keeps only those of its ground truth, and by `map`'s rule: the points within the
    /// radius (3-D) and above `min_z` mark the tiles.
    pub tile: f32,
    /// Side of each pooling window, cells (odd).
    pub windows: Vec<usize>,
    /// Height slices per cell, from `min_z` up.
    pub slices: usize,
    pub min_z: f32,
    /// Slice height, metres.
    pub slice: f32,
    /// Azimuth bins of the first-return ranges.
    pub azimuth_bins: usize,
    /// Width of the two hidden layers.
    pub hidden: usize,
}

impl Default for OccupancyConfig {
    fn default() -> Self {
        Self {
            radius: 50.0,
            cell: 0.4,
            tile: 10.0,
            windows: vec![3, 7, 15, 31, 63],
            slices: 20,
            min_z: -4.0,
            slice: 0.4,
            azimuth_bins: 720,
            hidden: 128,
        }
    }
}

impl OccupancyConfig {
    /// A small grid for tests.
    pub fn tiny() -> Self {
        Self {
            radius: 12.0,
            cell: 0.8,
            tile: 4.0,
            windows: vec![3, 7],
            slices: 8,
            min_z: -3.2,
            slice: 0.8,
            azimuth_bins: 90,
            hidden: 16,
        }
    }

    /// Cells per side of the grid.
    pub fn side(&self) -> usize {
        (2.0 * self.radius / self.cell).round() as usize
    }

    /// Features per cell ([`cell_features`]).
    pub fn feature_count(&self) -> usize {
        self.slices * (2 + self.windows.len()) + 2
    }

    pub fn validate(&self) -> Result<()> {
        let positive = |v: f32| v.is_finite() && v > 0.0;
        let sizes = positive(self.radius)
            && positive(self.cell)
            && positive(self.tile)
            && positive(self.slice)
            && self.min_z.is_finite();
        if !sizes {
            return Err(Error::invalid(
                "occupancy grid sizes must be finite and positive",
            ));
        }
        if self.side() == 0 || self.side() > 4096 || self.slices == 0 || self.slices > 256 {
            return Err(Error::invalid(format!(
                "occupancy grid of {} cells per side and {} slices is out of range",
                self.side(),
                self.slices
            )));
        }
        if self
            .windows
            .iter()
            .any(|&w| w == 0 || w % 2 == 0 || w > self.side())
            || !(1..=MAX_AZIMUTH_BINS).contains(&self.azimuth_bins)
            || !(1..=MAX_HIDDEN).contains(&self.hidden)
        {
            return Err(Error::invalid(format!(
                "occupancy windows must be odd and within the grid, azimuth bins 1..={MAX_AZIMUTH_BINS} \
                 and the width 1..={MAX_HIDDEN}"
            )));
        }
        // The per-slice grids a scan's features hold at once (counts, occupancy, one per window).
        let grid_values = self.side() * self.side() * self.slices * (self.windows.len() + 2);
        if grid_values > MAX_GRID_VALUES {
            return Err(Error::invalid(format!(
                "occupancy grid of {} cells per side, {} slices and {} windows needs {grid_values} \
                 values per scan, more than {MAX_GRID_VALUES}",
                self.side(),
                self.slices,
                self.windows.len()
            )));
        }
        Ok(())
    }
}

/// The occupancy network's JSON sidecar (`X.json` beside `X.safetensors`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OccupancySidecar {
    pub format: String,
    pub config: OccupancyConfig,
    /// Per feature, the training set's mean and standard deviation: the network reads
    /// standardised features.
    pub feature_mean: Vec<f32>,
    pub feature_std: Vec<f32>,
    /// The fill used when `complete` names none (chosen on the validation drives).
    pub fill: FillSettings,
    #[serde(default)]
    pub training: Option<TrainingState>,
}

impl OccupancySidecar {
    pub fn parse(json: &str, path: &Path) -> Result<Self> {
        let sidecar: Self = serde_json::from_str(json)
            .map_err(|e| Error::format(path, format!("occupancy sidecar: {e}")))?;
        if sidecar.format != OCCUPANCY_FORMAT {
            return Err(Error::format(
                path,
                format!(
                    "sidecar format {:?} is not an occupancy network's ({OCCUPANCY_FORMAT:?})",
                    sidecar.format
                ),
            ));
        }
        sidecar.config.validate()?;
        sidecar.fill.validate()?;
        let width = sidecar.config.feature_count();
        if sidecar.feature_mean.len() != width
            || sidecar.feature_std.len() != width
            || sidecar
                .feature_std
                .iter()
                .any(|s| !(s.is_finite() && *s > 0.0))
            || sidecar.feature_mean.iter().any(|m| !m.is_finite())
        {
            return Err(Error::format(
                path,
                format!(
                    "occupancy sidecar needs {width} finite feature means and positive deviations"
                ),
            ));
        }
        Ok(sidecar)
    }

    pub fn read(weights: &Path) -> Result<Self> {
        let path = sidecar_path(weights);
        let json = crate::input::read_text(&path, "sidecar")?;
        Self::parse(&json, &path)
    }
}

/// Features → two hidden ReLU layers → per slice a logit and a height.
#[derive(Module, Debug)]
pub struct OccupancyNetwork {
    pub layers: Vec<Dense>,
}

impl OccupancyNetwork {
    /// Seeded initial weights.
    pub fn new(config: &OccupancyConfig, seed: u64, device: &Device) -> Result<Self> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let widths = [
            config.feature_count(),
            config.hidden,
            config.hidden,
            2 * config.slices,
        ];
        Ok(Self {
            layers: widths
                .windows(2)
                .map(|w| Dense::new(w[0], w[1], &mut rng, device))
                .collect(),
        })
    }

    /// `[cells, features]` standardised → `[cells, 2 × slices]`: the logits, then the heights.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        self.layers.iter().enumerate().fold(x, |x, (i, layer)| {
            let y = layer.forward(x);
            if i < last { relu(y) } else { y }
        })
    }
}

/// Standardises `[rows, width]` features in place.
pub fn standardise(values: &mut [f32], mean: &[f32], std: &[f32]) {
    for row in values.chunks_exact_mut(mean.len()) {
        for ((v, m), s) in row.iter_mut().zip(mean).zip(std) {
            *v = (*v - m) / s;
        }
    }
}

/// A trained occupancy network for inference.
#[derive(Debug, Clone)]
pub struct OccupancyModel {
    network: OccupancyNetwork,
    sidecar: OccupancySidecar,
    device: Device,
}

/// Per cell of the crop and slice, the probability of a surface and its height.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    pub cells: Vec<u32>,
    /// `[cells, slices]`.
    pub probability: Vec<f32>,
    /// `[cells, slices]`, metres.
    pub height: Vec<f32>,
}

impl Loadable for OccupancyModel {
    fn from_file_bytes(path: &Path, weights: &[u8]) -> Result<Self> {
        let sidecar = OccupancySidecar::read(path)?;
        Self::from_sidecar(weights, sidecar).map_err(|e| Error::format(path, e.to_string()))
    }

    fn from_bytes(weights: &[u8], sidecar_json: &str) -> Result<Self> {
        let sidecar =
            OccupancySidecar::parse(sidecar_json, Path::new("<embedded occupancy sidecar>"))?;
        Self::from_sidecar(weights, sidecar)
    }
}

impl OccupancyModel {
    fn from_sidecar(weights: &[u8], sidecar: OccupancySidecar) -> Result<Self> {
        let device = Device::flex();
        let mut network = OccupancyNetwork::new(&sidecar.config, 0, &device)?;
        load_weights(&mut network, weights, "occupancy")?;
        Ok(Self::from_parts(network, sidecar, device))
    }

    pub fn from_parts(
        network: OccupancyNetwork,
        sidecar: OccupancySidecar,
        device: Device,
    ) -> Self {
        Self {
            network: network.valid(),
            sidecar,
            device: device.without_autodiff(),
        }
    }

    pub fn sidecar(&self) -> &OccupancySidecar {
        &self.sidecar
    }

    pub fn config(&self) -> &OccupancyConfig {
        &self.sidecar.config
    }

    /// SafeTensors bytes of the weights.
    pub fn weights(&self) -> Result<Vec<u8>> {
        weights_to_bytes(&self.network)
    }

    /// The probabilities and heights of every cell of a raw sensor-frame scan's crop.
    pub fn predict(&self, scan: &[Point]) -> Result<Prediction> {
        let config = self.config();
        let cells = crop_cells(scan, config);
        let slices = config.slices;
        if cells.is_empty() {
            return Ok(Prediction {
                cells,
                probability: Vec::new(),
                height: Vec::new(),
            });
        }
        let mut features = cell_features(scan, &cells, config);
        standardise(
            &mut features.values,
            &self.sidecar.feature_mean,
            &self.sidecar.feature_std,
        );
        let width = config.feature_count();
        let x = Tensor::<2>::from_data(
            TensorData::new(features.values, [cells.len(), width]),
            &self.device,
        );
        let out = self.network.forward(x);
        let n = cells.len();
        let probability = tensor_values(sigmoid(out.clone().slice([0..n, 0..slices])))?;
        let offsets = tensor_values(out.slice([0..n, slices..2 * slices]))?;
        let grid = Grid::new(config);
        let height = offsets
            .iter()
            .enumerate()
            .map(|(i, &o)| grid.slice_centre(i % slices) + o.clamp(-0.5, 0.5) * grid.slice)
            .collect();
        Ok(Prediction {
            cells,
            probability,
            height,
        })
    }

    /// The whole stage on `completion` (the scene completed so far) for `scan`: removes the
    /// points [`prune`] finds, then appends the fill (four points per (cell, slice) above the
    /// threshold, at the predicted height, each kept only when the completion has no point
    /// within the clearance); returns (points added, points removed).
    pub fn apply(
        &self,
        scan: &[Point],
        completion: &mut Vec<Point>,
        fill: FillSettings,
    ) -> Result<(usize, usize)> {
        fill.validate()?;
        let prediction = self.predict(scan)?;
        let before = completion.len();
        prune(&prediction, self.config(), scan, completion, fill)?;
        let pruned = before - completion.len();
        let added = fill_points(&prediction, self.config(), completion, fill)?;
        completion.extend_from_slice(&added);
        Ok((added.len(), pruned))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn configurations_too_large_to_hold_are_refused() {
        assert!(OccupancyConfig::default().validate().is_ok());
        let huge_grid = OccupancyConfig {
            cell: 0.01,
            slices: 256,
            ..OccupancyConfig::default()
        };
        assert!(huge_grid.validate().is_err());
        let wide = OccupancyConfig {
            hidden: MAX_HIDDEN + 1,
            ..OccupancyConfig::default()
        };
        assert!(wide.validate().is_err());
        let bins = OccupancyConfig {
            azimuth_bins: MAX_AZIMUTH_BINS + 1,
            ..OccupancyConfig::default()
        };
        assert!(bins.validate().is_err());
    }

    #[test]
    fn sidecars_of_another_kind_or_size_are_refused() {
        let config = OccupancyConfig::tiny();
        let width = config.feature_count();
        let good = OccupancySidecar {
            format: OCCUPANCY_FORMAT.into(),
            config,
            feature_mean: vec![0.0; width],
            feature_std: vec![1.0; width],
            fill: FillSettings::fill_only(0.5, 0.5),
            training: None,
        };
        let json = |s: &OccupancySidecar| serde_json::to_string(s).unwrap();
        assert!(OccupancySidecar::parse(&json(&good), Path::new("x.json")).is_ok());
        let short = OccupancySidecar {
            feature_std: vec![1.0; width - 1],
            ..good.clone()
        };
        assert!(OccupancySidecar::parse(&json(&short), Path::new("x.json")).is_err());
        let other = OccupancySidecar {
            format: "lidar-mcap-refiner/1".into(),
            ..good.clone()
        };
        assert!(OccupancySidecar::parse(&json(&other), Path::new("x.json")).is_err());
        let bad_fill = OccupancySidecar {
            fill: FillSettings::fill_only(1.0, 0.5),
            ..good
        };
        assert!(OccupancySidecar::parse(&json(&bad_fill), Path::new("x.json")).is_err());
    }
}
