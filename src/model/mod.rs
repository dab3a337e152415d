//! The LiDiff-style conditional point diffusion model on burn's Flex CPU backend.
//!
//! burn stays inside this module: the public API exchanges points (`&[Point]`, `Vec<Point>`).
//! [`train`] fits a teacher; [`CompletionModel`] loads one and completes raw scans with
//! DPM-Solver++; [`Distiller`] distils a teacher into a few-step student (ScoreLiDAR);
//! [`RefinerModel`] upsamples a coarse completion 6× (LiDiff's refinement), trained by
//! [`train_refiner`]. The three training loops share one skeleton in [`training`]. Every
//! random choice is seeded, and inference never builds an autodiff graph.

pub mod agreement;
pub mod benchmark;
pub mod checkpoint;
pub mod config;
pub mod diffusion;
pub mod free_space;
pub mod network;
pub mod occupancy;
pub mod pipeline;
pub mod preprocess;
pub mod refine;
pub mod sampler;
pub mod surface;
pub mod synthetic;
pub mod training;

pub use training::{distill, structural, teacher as train};

use std::path::Path;

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::error::{Error, Result};
use crate::geometry::Point;

pub use benchmark::benchmark;
pub use checkpoint::{Loadable, ModelRole, Sidecar, TrainingState};
pub use config::{ModelConfig, Preset};
pub use diffusion::NoiseSchedule;
pub use distill::{DistillConfig, DistillLosses, Distiller};
pub use network::cpu::keep_freed_memory;
pub use network::{Condition, DiffusionNetwork};
pub use pipeline::{
    AGREEMENT_VOXEL_RANGE, Agreement, Completion, DEFAULT_AGREEMENT_VOXEL, DEFAULT_FILL_DISTANCE,
    DEFAULT_FREE_SPACE_MARGIN, PipelineOptions, RefinerInput, complete_scan, sample_count,
};
pub use refine::{RefinerConfig, RefinerModel, RefinerNetwork};
pub use sampler::{GuidanceInterval, Solver, evenly_spaced_timesteps};
pub use structural::{KeypointMode, KeypointSelection};
pub use surface::{DEFAULT_SURFACE_CELL, MAX_SURFACE_CELL};
pub use train::{TrainOptions, TrainProgress, TrainSummary, TrainingPair, train, train_from};
pub use training::refiner::{
    RefinerExample, RefinerLoss, RefinerTrainOptions, train_refiner, train_refiner_from,
};
pub use training::{Artifacts, RunConfig, RunOptions};

/// The seed of item `index` (a scan, a diffusion sample) of a run seeded with `seed`: the
/// golden-ratio multiple spreads neighbouring indices over all 64 bits, so that they draw
/// unrelated streams; item 0 keeps `seed` itself.
pub fn item_seed(seed: u64, index: u64) -> u64 {
    seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// How to sample a completion.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleOptions {
    /// Strictly descending timesteps; the last step goes to clean data.
    pub timesteps: Vec<usize>,
    /// Classifier-free guidance weight `w` in `ε_u + w (ε_c − ε_u)` (1: condition only).
    pub cfg_weight: f32,
    /// The timesteps that get `cfg_weight`; the others sample with w = 1 (one forward).
    pub guidance_interval: GuidanceInterval,
    pub seed: u64,
    pub solver: Solver,
}

impl SampleOptions {
    /// The options of a run without diffusion (`--no-diffusion`): no timesteps, no guidance.
    pub fn without_diffusion(seed: u64, solver: Solver) -> Self {
        Self {
            timesteps: Vec::new(),
            cfg_weight: 1.0,
            guidance_interval: GuidanceInterval::ALL,
            seed,
            solver,
        }
    }

    /// The guidance weight at `timestep`: `cfg_weight` inside the interval, 1 outside it.
    pub fn weight_at(&self, timestep: usize) -> f32 {
        if self.guidance_interval.contains(timestep) {
            self.cfg_weight
        } else {
            1.0
        }
    }

    /// How many steps run the second, unconditional forward.
    pub fn guided_steps(&self) -> usize {
        if self.cfg_weight == 1.0 {
            0
        } else {
            self.guidance_interval.guided_steps(&self.timesteps)
        }
    }

    /// `steps` evenly spaced timesteps from 999, the teacher's default guidance weight and
    /// LiDiff's SDE solver.
    pub fn new(steps: usize) -> Self {
        Self {
            timesteps: evenly_spaced_timesteps(1000, steps),
            cfg_weight: ModelRole::Teacher.default_cfg(None),
            guidance_interval: GuidanceInterval::ALL,
            seed: 0,
            solver: Solver::DpmSolverPp2MSde,
        }
    }
}

/// A trained network on the Flex backend without autodiff, for inference.
#[derive(Debug, Clone)]
pub struct CompletionModel {
    network: DiffusionNetwork,
    sidecar: Sidecar,
    device: Device,
    schedule: NoiseSchedule,
}

impl Loadable for CompletionModel {
    fn from_file_bytes(path: &Path, weights: &[u8]) -> Result<Self> {
        let device = Device::flex();
        let sidecar = checkpoint::read_sidecar(path)?;
        let network = checkpoint::network_from_bytes(weights, &sidecar.config, &device)
            .map_err(|e| Error::format(path, e.to_string()))?;
        Ok(Self::from_parts(network, sidecar, device))
    }

    fn from_bytes(weights: &[u8], sidecar_json: &str) -> Result<Self> {
        let device = Device::flex();
        let sidecar = Sidecar::parse(sidecar_json, Path::new("<embedded sidecar>"))?;
        let network = checkpoint::network_from_bytes(weights, &sidecar.config, &device)?;
        Ok(Self::from_parts(network, sidecar, device))
    }
}

impl CompletionModel {
    /// Wraps a network (moved off autodiff if it was on it).
    pub fn from_parts(network: DiffusionNetwork, sidecar: Sidecar, device: Device) -> Self {
        let device = device.without_autodiff();
        let network = network.valid();
        let schedule = NoiseSchedule::from_config(&sidecar.config);
        Self {
            network,
            sidecar,
            device,
            schedule,
        }
    }

    pub fn config(&self) -> &ModelConfig {
        &self.sidecar.config
    }

    pub fn role(&self) -> ModelRole {
        self.sidecar.role
    }

    pub fn sidecar(&self) -> &Sidecar {
        &self.sidecar
    }

    /// The network, e.g. to initialise a student and an auxiliary model from a teacher.
    pub fn network(&self) -> &DiffusionNetwork {
        &self.network
    }

    pub fn schedule(&self) -> &NoiseSchedule {
        &self.schedule
    }

    /// The timesteps for `steps` sampling steps: ScoreLiDAR's lists for a student (linspace
    /// from 999: 8 → 999, 874, …, 125; only 1, 2, 4 or 8 steps), the same even spacing for a
    /// teacher at any count.
    pub fn timesteps(&self, steps: usize) -> Result<Vec<usize>> {
        self.sidecar.check_steps(steps)?;
        Ok(evenly_spaced_timesteps(
            self.config().diffusion_steps,
            steps,
        ))
    }

    /// Sampling options with the model's defaults for what the caller leaves out (steps and
    /// guidance: [`Sidecar::default_steps`], [`Sidecar::default_cfg`],
    /// [`Sidecar::default_guidance_interval`]); the one place the CLI, Python and the stage
    /// resolve them.
    pub fn sample_options(
        &self,
        steps: Option<usize>,
        cfg_weight: Option<f32>,
        guidance_interval: Option<GuidanceInterval>,
        seed: u64,
        solver: Solver,
    ) -> Result<SampleOptions> {
        let steps = steps.unwrap_or(self.sidecar.default_steps());
        Ok(SampleOptions {
            timesteps: self.timesteps(steps)?,
            cfg_weight: cfg_weight.unwrap_or(self.sidecar.default_cfg()),
            guidance_interval: guidance_interval
                .unwrap_or(self.sidecar.default_guidance_interval()),
            seed,
            solver,
        })
    }

    /// Saves weights and sidecar (the training state is kept as loaded).
    pub fn save(&self, path: &Path) -> Result<()> {
        checkpoint::save(&self.network, &self.sidecar, path)
    }

    /// The model input for a raw sensor-frame scan: cropped, and farthest-point sampled to
    /// what the condition encoder sees and what the scene starts from.
    pub fn prepare_scan(&self, scan: &[Point], seed: u64) -> Result<preprocess::ConditionSample> {
        Ok(self.crop_and_sample(scan, seed)?.1)
    }

    fn crop_and_sample(
        &self,
        scan: &[Point],
        seed: u64,
    ) -> Result<(Vec<Point>, preprocess::ConditionSample)> {
        let config = self.config();
        let cropped = preprocess::crop_scan(scan, config);
        if cropped.is_empty() {
            return Err(Error::invalid(format!(
                "scan has no points between {} and {} m above z = {}",
                config.min_range, config.max_range, config.min_z
            )));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sampled = preprocess::condition_sample(&cropped, config, &mut rng);
        Ok((cropped, sampled))
    }

    /// Crops, samples and encodes a scan for the diffusion samples drawn from it (the samples
    /// seeded with `seed`). A dense condition is encoded here once, for all of them.
    ///
    /// The sample seeded with `seed` starts from a cloud known here, so its first step's
    /// hierarchy (with the convolutions' tap pairs) is built here too, beside the encoding:
    /// neither depends on the other, and neither keeps two cores busy alone. A one-step
    /// completion spends about a third of its time on this work.
    pub fn prepare(&self, scan: &[Point], seed: u64) -> Result<PreparedScan> {
        let (cropped, sampled) = self.crop_and_sample(scan, seed)?;
        let config = self.config();
        let start = Start::new(&sampled.anchor, config, seed);
        let (condition, first) = rayon::join(
            || {
                self.network
                    .condition_encoder
                    .encode(&sampled.condition, config, &self.device)
            },
            || {
                let hierarchy =
                    network::SparseHierarchy::new(&start.absolute(&start.y), config, &self.device)?;
                hierarchy.build_tap_pairs();
                Ok::<_, Error>(hierarchy)
            },
        );
        Ok(PreparedScan {
            cropped,
            seed,
            condition: condition?,
            start,
            first: first?,
        })
    }

    /// The checks of [`sample`](Self::sample)'s options, made before any work on the scan.
    pub fn check_options(&self, opts: &SampleOptions) -> Result<()> {
        sampler::check_timesteps(&opts.timesteps, &self.schedule)?;
        if !opts.cfg_weight.is_finite() {
            return Err(Error::invalid(format!(
                "guidance weight must be finite, got {}",
                opts.cfg_weight
            )));
        }
        Ok(())
    }

    /// Guided noise prediction `ε_u + w (ε_c − ε_u)` for the absolute points `x_t`.
    pub fn guided_epsilon(
        &self,
        x_t: &[Point],
        timestep: usize,
        condition: &Condition,
        unconditional: &Condition,
        cfg_weight: f32,
    ) -> Result<Vec<f32>> {
        let hierarchy = network::SparseHierarchy::new(x_t, self.config(), &self.device)?;
        self.guided_epsilon_on(&hierarchy, timestep, condition, unconditional, cfg_weight)
    }

    /// [`guided_epsilon`](Self::guided_epsilon) on the hierarchy of `x_t`, built already.
    fn guided_epsilon_on(
        &self,
        hierarchy: &network::SparseHierarchy,
        timestep: usize,
        condition: &Condition,
        unconditional: &Condition,
        cfg_weight: f32,
    ) -> Result<Vec<f32>> {
        let config = self.config();
        let denoiser = &self.network.denoiser;
        let eps = if cfg_weight == 1.0 {
            denoiser.forward_hierarchy(hierarchy, timestep, condition, config)
        } else {
            let unguided = denoiser.forward_hierarchy(hierarchy, timestep, unconditional, config);
            if cfg_weight == 0.0 {
                unguided
            } else {
                let guided = denoiser.forward_hierarchy(hierarchy, timestep, condition, config);
                unguided.clone() + (guided - unguided) * cfg_weight
            }
        };
        tensor_values(eps)
    }

    /// Completes a raw sensor-frame scan: crop, farthest point sampling, the scan repeated to
    /// `scene_points` plus N(0, I) noise, then DPM-Solver++ on the offsets from the repeated
    /// scan. All solver state is local to this call.
    pub fn complete(&self, scan: &[Point], opts: &SampleOptions) -> Result<Vec<Point>> {
        self.check_options(opts)?;
        self.sample(&self.prepare(scan, opts.seed)?, opts)
    }

    /// One diffusion sample of a prepared scan with `opts.seed`: starting from the crop's
    /// `scan_points` farthest-point sample seeded with `opts.seed` (the prepared anchor when
    /// the seeds are the same), repeated to `scene_points`, plus noise seeded with it. A dense
    /// condition (`condition_points`) is the prepared one, shared by a scan's samples;
    /// otherwise each sample is conditioned on its own starting sample.
    pub fn sample(&self, prepared: &PreparedScan, opts: &SampleOptions) -> Result<Vec<Point>> {
        let config = self.config();
        self.check_options(opts)?;
        let (own_start, own_condition);
        // The prepared sample's first step runs on the hierarchy `prepare` built (the solver
        // evaluates its first step at the start it is given); another seed's sample starts
        // from its own farthest-point sample of the crop.
        let (start, condition, mut first) = if opts.seed == prepared.seed {
            (&prepared.start, &prepared.condition, Some(&prepared.first))
        } else {
            let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
            let anchor =
                preprocess::farthest_point_sample(&prepared.cropped, config.scan_points, &mut rng);
            let condition = if config.condition_points.is_some() {
                &prepared.condition
            } else {
                // Without a dense condition the condition is the anchor: each sample sees the
                // scan through its own sample of it, as before dense conditions existed.
                own_condition =
                    self.network
                        .condition_encoder
                        .encode(&anchor, config, &self.device)?;
                &own_condition
            };
            own_start = Start::new(&anchor, config, opts.seed);
            (&own_start, condition, None)
        };
        let unconditional = Condition::unconditional(config, &self.device);
        let y = sampler::dpm_solver_pp(
            &self.schedule,
            &opts.timesteps,
            opts.solver,
            start.y.clone(),
            opts.seed.wrapping_add(2),
            |y, timestep| {
                let weight = opts.weight_at(timestep);
                // The prepared hierarchy is the start's: used only while `y` is the start.
                match first.take() {
                    Some(h) if y == start.y.as_slice() => {
                        self.guided_epsilon_on(h, timestep, condition, &unconditional, weight)
                    }
                    _ => self.guided_epsilon(
                        &start.absolute(y),
                        timestep,
                        condition,
                        &unconditional,
                        weight,
                    ),
                }
            },
        )?;
        Ok(start.absolute(&y))
    }
}

/// Where a diffusion sample starts: the anchor repeated to `scene_points` (`x_init`) and the
/// N(0, I) offsets `y` from it, drawn from the sample's seed + 1.
struct Start {
    x_init: Vec<Point>,
    y: Vec<f32>,
}

impl Start {
    fn new(anchor: &[Point], config: &ModelConfig, seed: u64) -> Self {
        let x_init = preprocess::repeat_to_count(anchor, config.scene_points);
        let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(1));
        let y = (0..x_init.len() * 3)
            .map(|_| StandardNormal.sample(&mut rng))
            .collect();
        Self { x_init, y }
    }

    /// The absolute points `x_init + y`.
    fn absolute(&self, y: &[f32]) -> Vec<Point> {
        self.x_init
            .iter()
            .zip(y.chunks_exact(3))
            .map(|(p, d)| [p[0] + d[0], p[1] + d[1], p[2] + d[2]])
            .collect()
    }
}

/// A scan prepared for sampling ([`CompletionModel::prepare`]): its crop, the condition
/// encoded, and the start of the sample seeded with `seed` with its first step's hierarchy.
pub struct PreparedScan {
    cropped: Vec<Point>,
    seed: u64,
    condition: Condition,
    start: Start,
    first: network::SparseHierarchy,
}

/// The values of a tensor, row-major.
pub(crate) fn tensor_values<const D: usize>(tensor: Tensor<D>) -> Result<Vec<f32>> {
    tensor
        .into_data()
        .try_into_vec_as::<f32>()
        .map_err(|e| Error::Model(format!("reading a tensor: {e:?}")))
}
