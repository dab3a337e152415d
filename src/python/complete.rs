//! `lidar_mcap.complete`: one scan completed as the `complete` stage completes it.

use std::path::PathBuf;

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use super::{in_range, points_from, py_err};
use crate::model::pipeline::OccupancyStage;

/// Completes one scan (sensor frame) into a dense scene: float32 (M, 3), as `complete` writes
/// it. `model` is a checkpoint path (X.safetensors with X.json); None uses the model compiled
/// into the library. With `refine` (the default) the refiner (`refiner`, None: the embedded
/// one) refines the scan's own points plus the diffusion's points off the scan, and the scan's
/// own points follow (`scan_points=False` leaves them out); `refine=False` returns the coarse
/// diffusion output. `diffusion=False` is `complete --no-diffusion`. `samples` is `complete
/// --samples` (None: the model's default); refined points in the scan's free space are removed
/// with `free_space_margin` metres, as `complete` removes them (None keeps them:
/// `--keep-free-space`); `fill_max_distance` is `complete --fill-max-distance`; `surface_cell`
/// is `complete --surface-cell` (None leaves the refined points unprojected:
/// `--no-surface-projection`); `agreement` and `agreement_voxel` are `complete --agreement`
/// and `--agreement-voxel`; `occupancy=False` is `--no-occupancy` (the stage runs only after
/// the refiner, on a diffusion completion).
#[pyfunction]
#[pyo3(signature = (points, steps = None, seed = 0, model = None, cfg = None, refine = true, refiner = None, diffusion = true, scan_points = true, samples = None, free_space_margin = Some(crate::model::DEFAULT_FREE_SPACE_MARGIN), guidance_interval = None, fill_max_distance = None, surface_cell = Some(crate::model::DEFAULT_SURFACE_CELL), agreement = None, agreement_voxel = None, occupancy = true))]
#[allow(clippy::too_many_arguments)]
pub(super) fn complete(
    py: Python<'_>,
    points: &Bound<'_, PyAny>,
    steps: Option<usize>,
    seed: u64,
    model: Option<PathBuf>,
    cfg: Option<f32>,
    refine: bool,
    refiner: Option<PathBuf>,
    diffusion: bool,
    scan_points: bool,
    samples: Option<usize>,
    free_space_margin: Option<f32>,
    guidance_interval: Option<String>,
    fill_max_distance: Option<f32>,
    surface_cell: Option<f32>,
    agreement: Option<usize>,
    agreement_voxel: Option<f32>,
    occupancy: bool,
) -> PyResult<Py<PyArray2<f32>>> {
    use crate::model::{DEFAULT_FILL_DISTANCE, RefinerInput, complete_scan};
    use crate::stages::complete::{NamedModel, NamedOccupancy, NamedRefiner};
    if !diffusion
        && (!refine
            || model.is_some()
            || steps.is_some()
            || cfg.is_some()
            || samples.is_some()
            || guidance_interval.is_some()
            || fill_max_distance.is_some()
            || agreement.is_some())
    {
        return Err(PyValueError::new_err(
            "diffusion=False runs the refiner on the scan's own points: refine=False, model, steps, cfg, samples, guidance_interval, fill_max_distance and agreement do not apply",
        ));
    }
    if agreement.is_some() && !refine {
        return Err(PyValueError::new_err(
            "agreement composes the refiner's input: refine=False returns the samples as drawn",
        ));
    }
    if let Some(n) = agreement {
        in_range(
            "agreement",
            n,
            1,
            samples.unwrap_or(crate::model::checkpoint::MAX_SAMPLES),
        )?;
    }
    if agreement_voxel.is_some() && agreement.is_none() {
        return Err(PyValueError::new_err(
            "agreement_voxel is the voxel of agreement: pass agreement=N too",
        ));
    }
    let agreement_voxel = agreement_voxel.unwrap_or(crate::model::DEFAULT_AGREEMENT_VOXEL);
    let voxels = crate::model::AGREEMENT_VOXEL_RANGE;
    if !voxels.contains(&agreement_voxel) {
        return Err(PyValueError::new_err(format!(
            "agreement_voxel={agreement_voxel} is out of range: at least {} and at most {}",
            voxels.start(),
            voxels.end()
        )));
    }
    if let Some(limit) = fill_max_distance
        && !(limit > DEFAULT_FILL_DISTANCE && limit <= 50.0)
    {
        return Err(PyValueError::new_err(format!(
            "fill_max_distance={limit} is out of range: above the fill distance {DEFAULT_FILL_DISTANCE} and at most 50"
        )));
    }
    let guidance_interval = guidance_interval
        .map(|text| {
            text.parse::<crate::model::GuidanceInterval>()
                .map_err(|e| PyValueError::new_err(format!("guidance_interval: {e}")))
        })
        .transpose()?;
    if let Some(samples) = samples {
        in_range("samples", samples, 1, crate::model::checkpoint::MAX_SAMPLES)?;
    }
    if let Some(margin) = free_space_margin {
        in_range("free_space_margin", margin, 0.0, 50.0)?;
    }
    if let Some(cell) = surface_cell
        && !(cell > 0.0 && cell <= crate::model::MAX_SURFACE_CELL)
    {
        return Err(PyValueError::new_err(format!(
            "surface_cell={cell} is out of range: greater than 0 and at most {}",
            crate::model::MAX_SURFACE_CELL
        )));
    }
    if let Some(steps) = steps {
        // As `complete --steps`: a student samples with 1, 2, 4 or 8, a teacher with at most
        // its diffusion steps (both checked when the model is loaded).
        in_range("steps", steps, 1, 100_000)?;
    }
    if let Some(cfg) = cfg {
        in_range("cfg", cfg, 0.0, 20.0)?;
    }
    let scan = points_from(points, "points")?;
    // Set when `agreement` asks more samples than the model pools: a ValueError, found before
    // the diffusion runs.
    let mut pooled_too_few = None;
    let completed = py
        .detach(|| -> crate::Result<Vec<crate::geometry::Point>> {
            let named = if diffusion {
                Some(match &model {
                    Some(path) => NamedModel::load(path)?,
                    None => NamedModel::embedded()?.ok_or_else(|| {
                        crate::Error::invalid("no model is embedded in this build; pass model=PATH")
                    })?,
                })
            } else {
                None
            };
            let sample = match &named {
                Some(n) => n.model.sample_options(
                    steps,
                    cfg,
                    guidance_interval,
                    seed,
                    crate::model::Solver::DpmSolverPp2MSde,
                )?,
                None => crate::model::SampleOptions::without_diffusion(
                    seed,
                    crate::model::Solver::DpmSolverPp2MSde,
                ),
            };
            let refiner = if refine {
                Some(match &refiner {
                    Some(path) => NamedRefiner::load(path)?,
                    None => NamedRefiner::embedded()?.ok_or_else(|| {
                        crate::Error::invalid(
                            "no refiner is embedded in this build; pass refiner=PATH or refine=False",
                        )
                    })?,
                })
            } else {
                None
            };
            let input = if diffusion {
                RefinerInput::Anchored {
                    fill_distance: DEFAULT_FILL_DISTANCE,
                    fill_max_distance,
                    agreement: agreement.map(|min_samples| crate::model::Agreement {
                        min_samples,
                        voxel: agreement_voxel,
                    }),
                }
            } else {
                RefinerInput::Scan
            };
            let pooled = crate::model::sample_count(named.as_ref().map(|n| &n.model), samples);
            if agreement.is_some_and(|n| n > pooled) {
                pooled_too_few = Some(pooled);
                return Ok(Vec::new());
            }
            let runs = OccupancyStage::runs_with(diffusion, refiner.is_some());
            let occupancy = match occupancy && runs {
                true => NamedOccupancy::embedded()?,
                false => None,
            };
            let completion = complete_scan(
                named.as_ref().map(|n| &n.model),
                refiner.as_ref().map(|r| &r.model),
                occupancy.as_ref().map(|o| OccupancyStage {
                    model: &o.model,
                    fill: o.model.sidecar().fill,
                }),
                &scan,
                &sample,
                &crate::model::PipelineOptions {
                    input,
                    keep_scan: scan_points,
                    samples: pooled,
                    free_space_margin,
                    surface_cell,
                },
            )?;
            Ok(completion.points)
        })
        .map_err(py_err)?;
    if let (Some(pooled), Some(n)) = (pooled_too_few, agreement) {
        return Err(PyValueError::new_err(format!(
            "agreement={n} is out of range: 1 to the {pooled} samples the model pools"
        )));
    }
    let n = completed.len();
    let flat: Vec<f32> = completed.into_iter().flatten().collect();
    let array =
        Array2::from_shape_vec((n, 3), flat).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(array.into_pyarray(py).unbind())
}
