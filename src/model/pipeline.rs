//! The completion pipeline of one scan: the diffusion model's coarse scene, what the refiner
//! is given of it, and the refinement. The one place the stage, Python and the benchmarks run
//! it, so that `--no-diffusion` and the default differ only in the refiner's input.
//!
//! LiDiff refines the diffusion output alone. On real scans that throws away the one thing
//! known exactly, the sensor's points: the diffusion scatters ±0.2 m around surfaces the scan
//! already measured, and the refiner cannot undo errors that large. The default here
//! ([`RefinerInput::Anchored`]) gives the refiner the scan's own points where the sensor saw,
//! and the diffusion's points only where it did not (farther than `fill_distance` from every
//! scan point): the diffusion fills the unseen part of the scene, which is what completion is
//! for, and the refiner densifies both. The refined scene then keeps the scan's own points too.

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::occupancy::{FillSettings, OccupancyModel};
use super::preprocess::farthest_point_sample;
use super::{CompletionModel, RefinerModel, SampleOptions};
use crate::error::{Error, Result};
use crate::geometry::Point;
use crate::spatial::nearest_distances;

/// `--fill-distance`'s default, metres: diffusion points at least this far from every scan
/// point fill the refiner's input. Chosen on the simulated validation drive (seed 101).
pub const DEFAULT_FILL_DISTANCE: f32 = 0.1;

/// `--free-space-margin`'s default, metres: a refined point is removed when the beams on both
/// sides of it reached this much farther (`free_space`). Chosen on the simulated validation
/// drive (seed 101; docs/model.md).
pub const DEFAULT_FREE_SPACE_MARGIN: f32 = 0.5;

/// How the pipeline composes the stages around the diffusion model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PipelineOptions {
    /// What the refiner is given (no effect without a refiner).
    pub input: RefinerInput,
    /// The refined scene also holds the scan's own (cropped) points, as measured.
    pub keep_scan: bool,
    /// Remove refined points in the scan's free space with this margin, metres
    /// ([`super::free_space`]); `None` keeps them.
    pub free_space_margin: Option<f32>,
    /// Independent diffusion samples pooled into the coarse scene (≥ 1).
    pub samples: usize,
    /// Move the refined points onto the planes of the completion around them, with cells of
    /// this many metres ([`super::surface`]); `None` leaves them where the refiner put them.
    pub surface_cell: Option<f32>,
}

impl Default for PipelineOptions {
    fn default() -> Self {
        Self {
            input: RefinerInput::Anchored {
                fill_distance: DEFAULT_FILL_DISTANCE,
                fill_max_distance: None,
                agreement: None,
            },
            keep_scan: true,
            free_space_margin: Some(DEFAULT_FREE_SPACE_MARGIN),
            samples: 1,
            surface_cell: Some(super::surface::DEFAULT_SURFACE_CELL),
        }
    }
}

/// The seed of diffusion sample `k` of a scan sampled with `seed`: the scan's own seed for the
/// first (so one sample is the model's plain output), well-mixed others for the rest.
pub fn sample_seed(seed: u64, k: usize) -> u64 {
    super::item_seed(seed, k as u64)
}

/// The diffusion samples pooled per scan: `requested` (`--samples`), else the model's sidecar
/// default (`default_samples`, 1 when absent), and 1 without a diffusion model.
pub fn sample_count(model: Option<&CompletionModel>, requested: Option<usize>) -> usize {
    requested.unwrap_or(model.map_or(1, |m| m.sidecar().default_samples()))
}

/// `samples` independent completions of `scan` by `model`, pooled. The scan is cropped once;
/// each sample starts from its own farthest-point sample of it, repeated, plus fresh noise, and
/// lands its points somewhere else on the surfaces around it; pooled, they cover more of what
/// the sensor missed than one sample does. A dense condition is encoded once and shared.
pub fn diffusion_samples(
    model: &CompletionModel,
    scan: &[Point],
    sample: &SampleOptions,
    samples: usize,
) -> Result<Vec<Point>> {
    if samples == 0 {
        return Err(Error::invalid("the diffusion needs at least one sample"));
    }
    model.check_options(sample)?;
    let prepared = model.prepare(scan, sample.seed)?;
    let mut pooled = Vec::new();
    for k in 0..samples {
        let options = SampleOptions {
            seed: sample_seed(sample.seed, k),
            ..sample.clone()
        };
        pooled.extend(model.sample(&prepared, &options)?);
    }
    Ok(pooled)
}

/// What the refiner starts from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RefinerInput {
    /// The diffusion model's scene, as LiDiff refines it.
    Diffusion,
    /// The scan's own points only: no diffusion (the `--no-diffusion` baseline).
    Scan,
    /// The scan's own points, plus the diffusion's points at least `fill_distance` from every
    /// scan point (the unseen part of the scene) and, with `fill_max_distance`, closer than
    /// that to some scan point (fill only near what the sensor saw); with `agreement`, only the
    /// fill that several samples agree on, one point per voxel ([`super::agreement`]).
    Anchored {
        fill_distance: f32,
        fill_max_distance: Option<f32>,
        agreement: Option<Agreement>,
    },
}

/// `--agreement`: a fill voxel is kept when at least `min_samples` of the pooled samples have a
/// point in its 3×3×3 block of `voxel`-metre cells, and is given to the refiner as one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Agreement {
    pub min_samples: usize,
    pub voxel: f32,
}

/// `--agreement-voxel`'s default, metres: the refiner's own voxel, so a kept voxel is one
/// point of the refiner's grid, and agreeing samples have points in the same 0.3 m block.
pub const DEFAULT_AGREEMENT_VOXEL: f32 = 0.1;

/// The voxels `--agreement-voxel` takes, metres: below 1 cm no two samples' points share a
/// voxel (and far points' keys would near `i32`'s bounds), above 1 m one block spans 3 m.
pub const AGREEMENT_VOXEL_RANGE: std::ops::RangeInclusive<f32> = 0.01..=1.0;

impl Agreement {
    /// Checks the agreement against the samples pooled: it cannot ask for more than there are.
    pub fn check(&self, samples: usize) -> Result<()> {
        if samples > super::agreement::MAX_AGREEMENT_SAMPLES {
            return Err(Error::invalid(format!(
                "agreement counts at most {} samples, not {samples}",
                super::agreement::MAX_AGREEMENT_SAMPLES
            )));
        }
        if self.min_samples == 0 || self.min_samples > samples {
            return Err(Error::invalid(format!(
                "agreement of {} samples needs 1 to {samples} (the samples pooled)",
                self.min_samples
            )));
        }
        if !AGREEMENT_VOXEL_RANGE.contains(&self.voxel) {
            return Err(Error::invalid(format!(
                "agreement voxel {} m is out of range: at least {} and at most {} m",
                self.voxel,
                AGREEMENT_VOXEL_RANGE.start(),
                AGREEMENT_VOXEL_RANGE.end()
            )));
        }
        Ok(())
    }
}

impl RefinerInput {
    /// The name in the completion record: `diffusion`, `scan` or `scan+diffusion`.
    pub fn name(self) -> &'static str {
        match self {
            RefinerInput::Diffusion => "diffusion",
            RefinerInput::Scan => "scan",
            RefinerInput::Anchored { .. } => "scan+diffusion",
        }
    }

    /// Whether the diffusion model runs.
    pub fn uses_diffusion(self) -> bool {
        !matches!(self, RefinerInput::Scan)
    }

    /// The `complete` flags that compose this input, in one canonical spelling: what a
    /// refiner's sidecar records it was trained on (`trained_on`), so that `complete` can say
    /// when a run gives a refiner something else.
    pub fn flags(self) -> String {
        match self {
            RefinerInput::Diffusion => "--refiner-input diffusion".to_string(),
            RefinerInput::Scan => "--no-diffusion".to_string(),
            RefinerInput::Anchored {
                fill_distance,
                fill_max_distance,
                agreement,
            } => {
                let mut flags = format!("--fill-distance {fill_distance}");
                if let Some(limit) = fill_max_distance {
                    flags += &format!(" --fill-max-distance {limit}");
                }
                if let Some(a) = agreement {
                    flags += &format!(
                        " --agreement {} --agreement-voxel {}",
                        a.min_samples, a.voxel
                    );
                }
                flags
            }
        }
    }
}

/// One completed scan.
#[derive(Debug, Clone)]
pub struct Completion {
    /// The diffusion model's scene (`None` without diffusion).
    pub coarse: Option<Vec<Point>>,
    /// The completed scene: refined, or the coarse scene without a refiner.
    pub points: Vec<Point>,
    /// Points the refiner was given (0 without a refiner).
    pub refiner_input_points: usize,
    /// Seconds the refiner took (its input's composition included).
    pub refine_seconds: f64,
    /// Refined points removed for lying in the scan's free space.
    pub carved_points: usize,
    /// Points the occupancy stage added.
    pub occupancy_points: usize,
    /// Completed points the occupancy stage removed ([`super::occupancy::prune`]).
    pub occupancy_pruned_points: usize,
    /// Seconds the occupancy stage took (0 without it), apart from `refine_seconds`, so that
    /// a run's total less both is roughly the diffusion's share.
    pub occupancy_seconds: f64,
}

/// The occupancy stage of a completion ([`super::occupancy`]): its network and fill.
#[derive(Debug, Clone, Copy)]
pub struct OccupancyStage<'a> {
    pub model: &'a OccupancyModel,
    pub fill: FillSettings,
}

impl OccupancyStage<'_> {
    /// Whether the stage runs: it was chosen on refined diffusion completions, so the refiner
    /// alone (`--no-diffusion`) and the coarse scene go without it. Callers that decide whether
    /// to load the network ask here too.
    pub fn runs_with(diffusion: bool, refined: bool) -> bool {
        diffusion && refined
    }
}

/// What the refiner is given for `input`: the diffusion's `coarse` scene (`samples` samples of
/// equal size, pooled in order), and the refiner's crop of the scan (`cropped_scan`)
/// farthest-point sampled to `coarse_points` with `seed` (a smaller crop is used whole). The
/// one composition `complete` and `train-refiner` share, so a refiner is trained on exactly
/// what it will be given.
pub fn refiner_input(
    input: RefinerInput,
    coarse: &[Point],
    samples: usize,
    cropped_scan: &[Point],
    coarse_points: usize,
    seed: u64,
) -> Result<Vec<Point>> {
    let sample = || {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        farthest_point_sample(cropped_scan, coarse_points, &mut rng)
    };
    Ok(match input {
        RefinerInput::Diffusion => coarse.to_vec(),
        RefinerInput::Scan => sample(),
        RefinerInput::Anchored {
            fill_distance,
            fill_max_distance,
            agreement,
        } => {
            let unseen = unseen_mask(coarse, cropped_scan, fill_distance, fill_max_distance)?;
            let mut given = sample();
            match agreement {
                None => given.extend(masked(coarse, &unseen)),
                Some(agreement) => {
                    agreement.check(samples)?;
                    if !coarse.len().is_multiple_of(samples) {
                        return Err(Error::invalid(format!(
                            "{} coarse points are not {samples} samples of equal size",
                            coarse.len()
                        )));
                    }
                    // One nearest-distance pass over the pool, split by sample afterwards.
                    let size = (coarse.len() / samples).max(1);
                    let fills: Vec<Vec<Point>> = coarse
                        .chunks(size)
                        .zip(unseen.chunks(size))
                        .map(|(points, unseen)| masked(points, unseen))
                        .collect();
                    given.extend(super::agreement::agreed_fill(
                        &fills,
                        agreement.voxel,
                        agreement.min_samples,
                    ));
                }
            }
            given
        }
    })
}

/// The points of `coarse` at least `fill_distance` from every point of `scan` and, with
/// `fill_max_distance`, closer than that to some point of it, in order: one nearest-distance
/// pass decides both bounds.
pub fn unseen_points(
    coarse: &[Point],
    scan: &[Point],
    fill_distance: f32,
    fill_max_distance: Option<f32>,
) -> Result<Vec<Point>> {
    let unseen = unseen_mask(coarse, scan, fill_distance, fill_max_distance)?;
    Ok(masked(coarse, &unseen))
}

/// The points whose `mask` entry is set, in order.
fn masked(points: &[Point], mask: &[bool]) -> Vec<Point> {
    points
        .iter()
        .zip(mask)
        .filter(|(_, keep)| **keep)
        .map(|(p, _)| *p)
        .collect()
}

/// Per point of `coarse`, whether [`unseen_points`] keeps it.
fn unseen_mask(
    coarse: &[Point],
    scan: &[Point],
    fill_distance: f32,
    fill_max_distance: Option<f32>,
) -> Result<Vec<bool>> {
    if coarse.is_empty() || scan.is_empty() {
        // Every point is unseen, and none is near an empty scan.
        return Ok(vec![fill_max_distance.is_none(); coarse.len()]);
    }
    let within = |d: f64| fill_max_distance.is_none_or(|limit| d < limit as f64);
    Ok(nearest_distances(coarse, scan)?
        .into_iter()
        .map(|d| d >= fill_distance as f64 && within(d))
        .collect())
}

/// Completes one raw sensor-frame scan. `model` is needed unless the input is
/// [`RefinerInput::Scan`]; without `refiner` the coarse scene is the result (and the input must
/// use the diffusion). With `keep_scan` the refined scene also holds the scan's own points
/// (the refiner's crop), as measured: the refiner moves every point it is given, and a
/// measured point is better where it stands. With `free_space_margin` the refined points in the
/// scan's free space are removed first ([`super::free_space`]); with `surface_cell` the rest are
/// then moved onto the local planes of the completion ([`super::surface`]). With `occupancy`
/// the refined scene finally gets the occupancy stage's points where it has none (if it runs).
pub fn complete_scan(
    model: Option<&CompletionModel>,
    refiner: Option<&RefinerModel>,
    occupancy: Option<OccupancyStage>,
    scan: &[Point],
    sample: &SampleOptions,
    pipeline: &PipelineOptions,
) -> Result<Completion> {
    let PipelineOptions {
        input,
        keep_scan,
        free_space_margin,
        samples,
        surface_cell,
    } = *pipeline;
    let coarse = if input.uses_diffusion() {
        let model = model.ok_or_else(|| Error::invalid("no diffusion model to complete with"))?;
        Some(diffusion_samples(model, scan, sample, samples)?)
    } else {
        None
    };
    let Some(refiner) = refiner else {
        let points = coarse
            .clone()
            .ok_or_else(|| Error::invalid("completing without diffusion needs a refiner"))?;
        return Ok(Completion {
            coarse,
            points,
            refiner_input_points: 0,
            refine_seconds: 0.0,
            carved_points: 0,
            occupancy_points: 0,
            occupancy_pruned_points: 0,
            occupancy_seconds: 0.0,
        });
    };
    let start = Instant::now();
    let config = refiner.config();
    let cropped = config.crop_scan(scan);
    if input != RefinerInput::Diffusion && cropped.is_empty() {
        return Err(Error::invalid(format!(
            "scan has no points between {} and {} m above z = {}",
            config.min_range, config.max_range, config.min_z
        )));
    }
    // The scan's sample takes its own seed, apart from the diffusion's three.
    let given = refiner_input(
        input,
        coarse.as_deref().unwrap_or_default(),
        samples,
        &cropped,
        config.coarse_points,
        sample.seed.wrapping_add(3),
    )?;
    let refined = refiner
        .refine(&given, scan)
        .map_err(|e| Error::invalid(format!("refining: {e}")))?;
    let (mut points, carved_points) = match free_space_margin {
        Some(margin) => super::free_space::carve(refined, scan, margin),
        None => (refined, 0),
    };
    if let Some(cell) = surface_cell {
        super::surface::project(&mut points, &cropped, cell);
    }
    if keep_scan {
        points.extend(cropped);
    }
    let refine_seconds = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let stage = occupancy.filter(|_| OccupancyStage::runs_with(input.uses_diffusion(), true));
    let (occupancy_points, occupancy_pruned_points) = match stage {
        Some(stage) => stage.model.apply(scan, &mut points, stage.fill)?,
        None => (0, 0),
    };
    Ok(Completion {
        coarse,
        points,
        refiner_input_points: given.len(),
        refine_seconds,
        carved_points,
        occupancy_points,
        occupancy_pruned_points,
        occupancy_seconds: start.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests;
