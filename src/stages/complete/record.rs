//! The `lidar-mcap.completion` record a run ends with.

use std::time::Instant;

use crate::mcap_io::records::{CommaList, CompletionRecord, Decimals};
use crate::mcap_io::topics::{COMPLETION_COARSE_POINTS, COMPLETION_MAP_POINTS};
use crate::model::RefinerInput;

use super::Run;

/// `/completion/map` as written, for the completion record and the summary.
pub(super) struct MapWritten {
    pub(super) world_frame: String,
    pub(super) voxel_size: f32,
    pub(super) points: usize,
}

impl Run<'_> {
    /// The `lidar-mcap.completion` record: everything needed to tell how the scenes were made
    /// (networks by name and hash, sampling, refiner input), and timings only when asked for,
    /// so that the same input and seed give the same bytes.
    pub(super) fn record(
        &self,
        map: Option<&MapWritten>,
        seen: usize,
        median: f64,
        start: Instant,
    ) -> CompletionRecord {
        let (options, model, refiner) = (self.options, self.networks.model, self.networks.refiner);
        let sampling = &self.networks.sampling;
        let config = model.map(|m| m.model.config());
        let refiner_config = refiner.map(|r| r.model.config());
        let refiner_input = refiner.map(|_| options.refiner_input);
        let (fill_distance, fill_max_distance, agreement) = match refiner_input {
            Some(RefinerInput::Anchored {
                fill_distance,
                fill_max_distance,
                agreement,
            }) => (Some(fill_distance), fill_max_distance, agreement),
            _ => (None, None, None),
        };
        let timing = |seconds: f64| options.record_timing.then_some(Decimals(seconds));
        CompletionRecord {
            coarse_source: Some(if model.is_some() { "diffusion" } else { "scan" }.into()),
            model: model.map(|m| m.name.clone()),
            model_sha256: model.map(|m| m.sha256.clone()),
            role: model.map(|m| m.model.role().name().into()),
            preset: config.map(|c| c.preset.to_string()),
            steps: model.map(|_| sampling.timesteps.len()),
            timesteps: model.map(|_| CommaList(sampling.timesteps.clone())),
            cfg_weight: model.map(|_| sampling.cfg_weight),
            guidance_interval: model.map(|_| sampling.guidance_interval.to_string()),
            guided_steps: model.map(|_| sampling.guided_steps()),
            samples: model.map(|_| self.networks.samples),
            solver: model.map(|_| format!("{:?}", options.solver)),
            seed: options.seed,
            scan_points: config.map(|c| c.scan_points),
            condition_points: config.and_then(|c| c.condition_points),
            scene_points: config.map(|c| c.scene_points),
            scans: self.tally.scans,
            refiner: refiner.map(|r| r.name.clone()),
            refiner_sha256: refiner.map(|r| r.sha256.clone()),
            refiner_preset: refiner_config.map(|c| c.preset.to_string()),
            upsampling: refiner_config.map(|c| c.upsampling),
            coarse_topic: self.coarse_channel.map(|_| COMPLETION_COARSE_POINTS.into()),
            refiner_input: refiner_input.map(|i| i.name().into()),
            fill_distance,
            fill_max_distance,
            agreement: agreement.map(|a| a.min_samples),
            agreement_voxel: agreement.map(|a| a.voxel),
            includes_scan: refiner.map(|_| options.keep_scan),
            free_space_margin: refiner.and(options.free_space_margin),
            carved_points: refiner
                .and(options.free_space_margin)
                .map(|_| self.tally.carved_points),
            surface_cell: refiner.and(options.surface_cell),
            occupancy: self.networks.occupancy.map(|(o, _)| o.name.clone()),
            occupancy_sha256: self.networks.occupancy.map(|(o, _)| o.sha256.clone()),
            occupancy_threshold: self.networks.occupancy.map(|(_, f)| f.threshold),
            occupancy_clearance: self.networks.occupancy.map(|(_, f)| f.clearance),
            occupancy_points: self.networks.occupancy.map(|_| self.tally.occupancy_points),
            occupancy_prune_threshold: self.networks.occupancy.map(|(_, f)| f.prune_threshold),
            // A distance is a setting of the prune only when the prune runs.
            occupancy_prune_distance: self
                .networks
                .occupancy
                .filter(|(_, f)| f.prunes())
                .map(|(_, f)| f.prune_distance),
            occupancy_pruned_points: self
                .networks
                .occupancy
                .map(|_| self.tally.occupancy_pruned_points),
            refiner_scan_points: match refiner_input {
                Some(RefinerInput::Diffusion) | None => None,
                Some(_) => refiner_config.map(|c| c.coarse_points),
            },
            seconds_per_scan_median: timing(median),
            refine_seconds_per_scan_median: refiner
                .and_then(|_| timing(crate::bench::median(&self.tally.refine_seconds))),
            occupancy_seconds_per_scan_median: self
                .networks
                .occupancy
                .and_then(|_| timing(crate::bench::median(&self.tally.occupancy_seconds))),
            seconds_total: timing(start.elapsed().as_secs_f64()),
            map_topic: map.map(|_| COMPLETION_MAP_POINTS.into()),
            world_frame: map.map(|m| m.world_frame.clone()),
            map_voxel_size: map.map(|m| m.voxel_size),
            map_points: map.map(|m| m.points),
            dropped_non_finite_points: (self.tally.dropped > 0).then_some(self.tally.dropped),
            scan_range: options.scans.map(|_| {
                let (start, end) = self.range.clamped(seen);
                format!("{start}..{end}")
            }),
        }
    }
}
