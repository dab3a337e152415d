//! Training the occupancy stage ([`crate::model::occupancy`]): per (cell, slice), a binary
//! cross-entropy on whether the ground truth holds a point there, plus the squared error of the
//! predicted height where it does. Cells are sampled from each scan's crop once, when the
//! examples are read; every step draws a minibatch of them. Adam with warm-up and cosine decay
//! on the shared [`RunLog`] skeleton, so checkpoints, `--resume` and the loss log work as for
//! the other networks.

use std::path::Path;
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::relu;
use burn::tensor::{Tensor, TensorData};
use rand::Rng;
use rand::seq::index::sample;

use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::model::checkpoint;
use crate::model::occupancy::{
    FillSettings, OCCUPANCY_FORMAT, OccupancyConfig, OccupancyNetwork, OccupancySidecar,
    cell_features, cell_targets, crop_cells, standardise,
};

use super::{LossRow, RunLog, RunOptions, csv_field, resume_adam, save_adam};

/// Sampled cells of many scans: features `[n, features]`, and per slice the occupancy and the
/// height target `[n, slices]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OccupancyExamples {
    pub features: Vec<f32>,
    pub occupied: Vec<f32>,
    pub height: Vec<f32>,
    /// Scans whose cells were added.
    pub scans: usize,
}

impl OccupancyExamples {
    /// Adds up to `cells` cells of one scan's crop, drawn without replacement by `rng`.
    pub fn add_scan(
        &mut self,
        scan: &[Point],
        ground_truth: &[Point],
        config: &OccupancyConfig,
        cells: usize,
        rng: &mut impl Rng,
    ) {
        let crop = crop_cells(scan, config);
        let mut picked: Vec<u32> = sample(rng, crop.len(), cells.min(crop.len()))
            .into_iter()
            .map(|i| crop[i])
            .collect();
        picked.sort_unstable();
        self.features
            .extend(cell_features(scan, &picked, config).values);
        let (occupied, height) = cell_targets(ground_truth, &picked, config);
        self.occupied.extend(occupied);
        self.height.extend(height);
        self.scans += 1;
    }
}

/// One row of the occupancy network's loss log.
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyLoss {
    pub step: usize,
    /// Cross-entropy plus height error.
    pub loss: f64,
    pub cross_entropy: f64,
    pub height: f64,
    pub learning_rate: f64,
    pub seconds: f64,
}

impl LossRow for OccupancyLoss {
    const HEADER: &'static str = "step,loss,cross_entropy,height,learning_rate,seconds";
    const TITLE: &'static str = "occupancy loss";

    fn step(&self) -> usize {
        self.step
    }

    fn headline(&self) -> f64 {
        self.loss
    }

    fn to_csv(&self) -> String {
        format!(
            "{},{},{},{},{:e},{:.4}",
            self.step, self.loss, self.cross_entropy, self.height, self.learning_rate, self.seconds
        )
    }

    fn from_csv(line: &str, path: &Path, line_number: usize) -> Result<Self> {
        let f: Vec<&str> = line.split(',').collect();
        let float = |i, name| csv_field::<f64>(&f, i, name, path, line_number);
        Ok(Self {
            step: csv_field(&f, 0, "step", path, line_number)?,
            loss: float(1, "loss")?,
            cross_entropy: float(2, "cross_entropy")?,
            height: float(3, "height")?,
            learning_rate: float(4, "learning_rate")?,
            seconds: float(5, "seconds")?,
        })
    }

    fn seconds(&self) -> f64 {
        self.seconds
    }

    fn series(&self) -> Vec<(&'static str, Option<f64>)> {
        vec![
            ("cross-entropy", Some(self.cross_entropy)),
            ("height", Some(self.height)),
        ]
    }
}

/// What a finished occupancy run did.
pub type OccupancySummary = super::RunSummary;

/// Per feature, the mean and (population) standard deviation, a zero deviation read as 1.
fn feature_statistics(features: &[f32], width: usize) -> (Vec<f32>, Vec<f32>) {
    let rows = (features.len() / width).max(1) as f64;
    let mut sum = vec![0.0f64; width];
    let mut squares = vec![0.0f64; width];
    for row in features.chunks_exact(width) {
        for (i, &v) in row.iter().enumerate() {
            sum[i] += v as f64;
            squares[i] += (v as f64) * (v as f64);
        }
    }
    let mean: Vec<f64> = sum.iter().map(|s| s / rows).collect();
    let std = squares
        .iter()
        .zip(&mean)
        .map(|(q, m)| {
            let s = (q / rows - m * m).max(0.0).sqrt();
            if s > 1e-6 { s as f32 } else { 1.0 }
        })
        .collect();
    (mean.into_iter().map(|m| m as f32).collect(), std)
}

/// Trains the occupancy network on `examples`, `batch` cells a step; `fill` goes into every
/// checkpoint's sidecar as the fill `complete` uses by default.
pub fn train_occupancy(
    config: &OccupancyConfig,
    examples: &OccupancyExamples,
    batch: usize,
    fill: FillSettings,
    opts: &RunOptions,
    on_step: &mut dyn FnMut(&OccupancyLoss),
) -> Result<OccupancySummary> {
    config.validate()?;
    fill.validate()?;
    opts.run.validate()?;
    let (width, slices) = (config.feature_count(), config.slices);
    let n = examples.occupied.len() / slices;
    if n == 0 || batch == 0 {
        return Err(Error::invalid(
            "occupancy training needs at least one cell and a batch of at least one",
        ));
    }
    if examples.features.len() != n * width || examples.height.len() != n * slices {
        return Err(Error::invalid(
            "occupancy examples have features or targets of another grid",
        ));
    }
    let device = super::training_device();
    let optimizer: ModuleOptimizer = AdamConfig::new().init();
    let (mut network, mut optimizer, first_step, seconds_before, mean, std) =
        match &opts.artifacts.resume {
            None => {
                let (mean, std) = feature_statistics(&examples.features, width);
                let network = OccupancyNetwork::new(config, opts.run.seed, &device)?;
                (network, optimizer, 0, 0.0, mean, std)
            }
            Some(path) => {
                let sidecar = OccupancySidecar::read(path)?;
                if &sidecar.config != config {
                    return Err(Error::invalid(format!(
                        "{}: occupancy network was trained with another configuration",
                        path.display()
                    )));
                }
                let state = sidecar.training.clone().ok_or_else(|| {
                    Error::format(path, "checkpoint has no training state to resume")
                })?;
                let mut network = OccupancyNetwork::new(config, 0, &device)?;
                checkpoint::load_weights_file(&mut network, path, "occupancy")?;
                let (network, optimizer) = resume_adam(network, &state, path, optimizer)?;
                let (mean, std) = (sidecar.feature_mean, sidecar.feature_std);
                (network, optimizer, state.step, state.seconds, mean, std)
            }
        };
    let mut log =
        RunLog::<OccupancyLoss>::open(&opts.run, &opts.artifacts, first_step, seconds_before)?;
    while !log.is_finished() {
        let start = Instant::now();
        let step = log.completed_steps();
        let lr = log.learning_rate();
        let mut rng = log.rng();
        let rows: Vec<usize> = (0..batch).map(|_| rng.random_range(0..n)).collect();
        let gather = |values: &[f32], w: usize| -> Vec<f32> {
            rows.iter()
                .flat_map(|&r| values[r * w..(r + 1) * w].iter().copied())
                .collect()
        };
        let tensor = |values: Vec<f32>, w: usize| {
            Tensor::<2>::from_data(TensorData::new(values, [batch, w]), &device)
        };
        // Standardised per batch: a standardised copy of every cell would double the
        // examples' memory.
        let mut features = gather(&examples.features, width);
        standardise(&mut features, &mean, &std);
        let x = tensor(features, width);
        let y = tensor(gather(&examples.occupied, slices), slices);
        let z = tensor(gather(&examples.height, slices), slices);
        let out = network.forward(x);
        let logits = out.clone().slice([0..batch, 0..slices]);
        let heights = out.slice([0..batch, slices..2 * slices]);
        // ln(1 + e^l) − y l, computed as max(l, 0) − y l + ln(1 + e^−|l|).
        let cross_entropy = (relu(logits.clone()) - logits.clone() * y.clone()
            + logits.abs().neg().exp().log1p())
        .mean();
        let occupied = y.clone().sum().into_scalar::<f32>().max(1.0);
        let height = ((heights - z).square() * y).sum() / occupied;
        let loss = cross_entropy.clone() + height.clone();
        let value = loss.clone().into_scalar::<f32>() as f64;
        if !value.is_finite() {
            return Err(Error::Model(format!(
                "occupancy loss became {value} at step {}",
                step + 1
            )));
        }
        let (cross_entropy, height) = (
            cross_entropy.into_scalar::<f32>() as f64,
            height.into_scalar::<f32>() as f64,
        );
        let grads = GradientsParams::from_grads(loss.backward(), &network);
        network = optimizer.step(lr, network, grads);
        let row = OccupancyLoss {
            step: step + 1,
            loss: value,
            cross_entropy,
            height,
            learning_rate: lr,
            seconds: start.elapsed().as_secs_f64(),
        };
        let due = log.record(row.clone())?;
        on_step(&row);
        if due {
            let output = &opts.artifacts.output;
            let optimizer_file = save_adam(&optimizer, output)?;
            let sidecar = OccupancySidecar {
                format: OCCUPANCY_FORMAT.to_string(),
                config: config.clone(),
                feature_mean: mean.clone(),
                feature_std: std.clone(),
                fill,
                training: Some(log.training_state(optimizer_file, checkpoint::param_ids(&network))),
            };
            checkpoint::save_module(&network.valid(), &sidecar, output)?;
            log.checkpointed()?;
        }
    }
    Ok(log.summary())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Loadable;
    use crate::model::occupancy::OccupancyModel;
    use crate::model::synthetic::synthetic_pair;
    use crate::model::training::RunConfig;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn examples(config: &OccupancyConfig) -> OccupancyExamples {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut examples = OccupancyExamples::default();
        for seed in 0..4 {
            let pair = synthetic_pair(seed, 10.0, 0.25, 16);
            examples.add_scan(&pair.scan, &pair.ground_truth, config, 200, &mut rng);
        }
        examples
    }

    #[test]
    fn training_lowers_the_loss_and_the_checkpoint_predicts_as_trained() {
        let config = OccupancyConfig::tiny();
        let examples = examples(&config);
        assert!(examples.occupied.iter().any(|&o| o > 0.0));
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("occupancy.safetensors");
        let fill = FillSettings::fill_only(0.5, 0.3);
        let run = RunConfig::new(300, 3e-3).warmup_cosine(10);
        let summary = train_occupancy(
            &config,
            &examples,
            128,
            fill,
            &RunOptions::new(run, &out),
            &mut |_| {},
        )
        .unwrap();
        assert!(
            summary.final_loss < 0.7 * summary.initial_loss,
            "loss {} -> {}",
            summary.initial_loss,
            summary.final_loss
        );
        let model = OccupancyModel::load(&out).unwrap();
        assert_eq!(model.sidecar().fill, fill);
        let pair = synthetic_pair(9, 10.0, 0.25, 16);
        let p = model.predict(&pair.scan).unwrap();
        assert!(p.probability.iter().all(|v| (0.0..=1.0).contains(v)));
        // Deterministic: the same scan gives the same fill.
        let stage = || {
            let mut completion = pair.scan.clone();
            model.apply(&pair.scan, &mut completion, fill).unwrap();
            completion
        };
        assert_eq!(stage(), stage());
    }

    #[test]
    fn statistics_standardise_each_feature() {
        let (mean, std) = feature_statistics(&[1.0, 5.0, 3.0, 5.0], 2);
        assert_eq!(mean, vec![2.0, 5.0]);
        assert_eq!(std, vec![1.0, 1.0]);
    }
}
