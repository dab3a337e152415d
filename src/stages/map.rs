//! `map`: two streaming passes over an ingested MCAP. Pass 1 builds the static map; pass 2 copies
//! every input record and adds each scan's ground truth (`/ground_truth/points`), then the map
//! itself (`/map/points`) and a `lidar-mcap.map` metadata record. Memory is bounded by the map.

use std::path::Path;
use std::time::Instant;

use crate::cloud::Cloud;
use crate::error::{Error, Result};
use crate::map::{FrozenMap, GroundTruthMap, LeaveOneOutMap, MapConfig};
use crate::mcap_io::McapOptions;
use crate::mcap_io::pairing::ScanPairer;
use crate::mcap_io::records::{Decimals, MapRecord, OrNone};
use crate::mcap_io::topics::{GROUND_TRUTH_POINTS, LIDAR_FRAME, MAP_POINTS, WORLD_FRAME};
use crate::mcap_io::{CloudEncoding, Coloring, InputEvent};
use crate::stages::StageInput;

/// Options of the map stage.
#[derive(Debug, Clone)]
pub struct MapStageOptions {
    pub config: MapConfig,
    /// Topic of the input scans.
    pub topic: String,
    /// The fixed frame of a ROS 2 log's tf2 tree (`None`: world, then map, then odom).
    pub world_frame: Option<String>,
    /// `/map/points` is split into messages of at most this many points (sorted by voxel).
    pub max_points_per_map_message: usize,
    pub mcap: McapOptions,
}

impl Default for MapStageOptions {
    fn default() -> Self {
        Self {
            config: MapConfig::default(),
            topic: crate::mcap_io::topics::SCAN_POINTS.to_string(),
            world_frame: None,
            max_points_per_map_message: 2_000_000,
            mcap: McapOptions::default(),
        }
    }
}

/// The channels `map` adds.
const NEW_TOPICS: &[&str] = &[GROUND_TRUTH_POINTS, MAP_POINTS];

/// Progress of the two passes.
#[derive(Debug, Clone, Copy)]
pub enum MapProgress {
    /// Scans read in pass 1, of `total` (0 where the input has no statistics).
    Build { scans: usize, total: usize },
    /// Scans given their ground truth in pass 2, of `total`.
    Crop { scans: usize, total: usize },
}

/// What the stage did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MapSummary {
    pub scans: usize,
    pub points_in: u64,
    pub points_kept: u64,
    pub map_points: usize,
    pub ground_truth_points_mean: f64,
    /// Points dropped for a non-finite coordinate (ROS 2 clouds with `is_dense: false`).
    pub dropped_non_finite_points: u64,
    /// Whether labels decided which voxels are static (any scan had labels), so that
    /// `min_scans_per_voxel` was not used.
    pub labels_decide: bool,
    pub build_seconds: f64,
    pub crop_seconds: f64,
    pub output_bytes: u64,
}

/// A built map: the frozen map, and with `leave_one_out` the voxels each scan's ground truth
/// is cut from.
pub struct BuiltMap {
    pub map: FrozenMap,
    pub leave_one_out: Option<LeaveOneOutMap>,
    pub scans: usize,
    /// Points offered and points that passed the label and range filters.
    pub counts: (u64, u64),
    /// Whether any scan had labels (they then decide which voxels are static).
    pub labelled: bool,
}

/// Builds the map of `input` (pass 1) without writing anything, its scans paired by `pairer`.
pub fn build_map(
    input: &StageInput,
    mut pairer: ScanPairer,
    options: &MapStageOptions,
    on_scan: &mut dyn FnMut(usize),
) -> Result<BuiltMap> {
    let mut map = GroundTruthMap::new();
    let mut scans = 0;
    input.stream(|event| {
        if let Some(scan) = pairer.offer(&event)? {
            map.insert_scan(&scan.cloud, &scan.world_from_lidar, &options.config);
            scans += 1;
            on_scan(scans);
        }
        Ok(())
    })?;
    pairer.finish()?;
    let counts = map.counts();
    let labelled = map.labelled_scans() > 0;
    let leave_one_out = options
        .config
        .leave_one_out
        .then(|| LeaveOneOutMap::new(&map));
    Ok(BuiltMap {
        map: map.freeze(&options.config),
        leave_one_out,
        scans,
        counts,
        labelled,
    })
}

pub fn run_map(
    input: &Path,
    output: &Path,
    options: &MapStageOptions,
    on_progress: &mut dyn FnMut(MapProgress),
) -> Result<MapSummary> {
    let build_start = Instant::now();
    let input = StageInput::open(input)?;
    options.config.validate()?;
    input.check_output(output, NEW_TOPICS)?;
    let total = input.messages_on(&options.topic);
    // One pairer's pose source (a ROS 2 log's tf2 tree, read once) for both passes.
    let pairer = input.scan_pairer(&options.topic, options.world_frame.as_deref())?;
    let BuiltMap {
        map,
        leave_one_out,
        scans,
        counts: (points_in, points_kept),
        labelled,
    } = build_map(&input, pairer.restarted(), options, &mut |scans| {
        on_progress(MapProgress::Build { scans, total })
    })?;
    if map.is_empty() {
        return Err(Error::invalid(format!(
            "{}: the map is empty: no point passed the label and range filters",
            input.path().display()
        )));
    }
    let build_seconds = build_start.elapsed().as_secs_f64();

    let crop_start = Instant::now();
    let mut out = input.output(output, &options.mcap, NEW_TOPICS)?;
    // In the scans' encoding: a ROS 2 log stays a ROS 2 log.
    let encoding = input
        .cloud_encoding(&options.topic)
        .unwrap_or(CloudEncoding::Protobuf);
    let gt_channel = out.add_cloud_channel(GROUND_TRUTH_POINTS, encoding)?;
    let map_channel = out.add_cloud_channel(MAP_POINTS, encoding)?;
    let mut pairer = pairer;
    let mut done = 0usize;
    let mut gt_total = 0u64;
    let mut first_stamp = None;
    let mut world_frame = WORLD_FRAME.to_string();
    input.stream(|event| {
        out.copy(&event)?;
        let InputEvent::Message { .. } = &event else {
            return Ok(());
        };
        if let Some(scan) = pairer.offer(&event)? {
            if first_stamp.is_none() {
                first_stamp = Some(scan.timestamp_nanos);
                world_frame = scan.world_frame.clone();
            }
            let crop = match &leave_one_out {
                Some(loo) => loo.crop(
                    &scan.cloud,
                    done as u32,
                    &scan.world_from_lidar,
                    &options.config,
                ),
                None => map.crop(&scan.cloud.points, &scan.world_from_lidar, &options.config),
            };
            let (points, labels) = crop.ok_or_else(|| {
                Error::invalid(format!(
                    "scan at {} ns has a singular pose",
                    scan.timestamp_nanos
                ))
            })?;
            gt_total += points.len() as u64;
            let has_labels = labels.iter().any(|l| *l != 0);
            let cloud = Cloud {
                points,
                intensity: None,
                labels: has_labels.then_some(labels),
            };
            let frame = if scan.frame_id.is_empty() {
                LIDAR_FRAME
            } else {
                &scan.frame_id
            };
            out.write_cloud(
                gt_channel,
                done as u32,
                scan.header.log_time,
                &cloud,
                frame,
                scan.timestamp_nanos,
                Coloring::Auto,
            )?;
            done += 1;
            on_progress(MapProgress::Crop {
                scans: done,
                total: scans,
            });
        }
        Ok(())
    })?;
    pairer.finish()?;

    let stamp = first_stamp.unwrap_or(0);
    let has_labels = map.labels.iter().any(|l| *l != 0);
    let chunk = options.max_points_per_map_message;
    for (i, cloud) in map.clouds(chunk, has_labels).enumerate() {
        out.write_cloud(
            map_channel,
            i as u32,
            stamp,
            &cloud,
            &world_frame,
            stamp,
            Coloring::Auto,
        )?;
    }
    let crop_seconds = crop_start.elapsed().as_secs_f64();
    let ground_truth_points_mean = if done > 0 {
        gt_total as f64 / done as f64
    } else {
        0.0
    };
    let c = &options.config;
    out.write_record(&MapRecord {
        voxel_size: c.voxel_size,
        voxel_mode: format!("{:?}", c.voxel_mode).to_lowercase(),
        min_range: c.min_range,
        min_scans_per_voxel: c.min_scans_per_voxel,
        label_filter: if has_labels {
            "1 < label < 252".into()
        } else {
            "none (no labels)".into()
        },
        radius: c.radius,
        min_z: c.min_z,
        max_z: OrNone(c.max_z),
        cell_size: OrNone(c.cell_size),
        scans,
        points_in,
        points_kept,
        map_points: map.len(),
        ground_truth_points_mean: Decimals(ground_truth_points_mean),
        leave_one_out: Some(c.leave_one_out),
        voxel_filter: Some(if labelled { "labels" } else { "min_scans" }.into()),
    })?;
    let output_bytes = out.finish()?;
    Ok(MapSummary {
        scans,
        points_in,
        points_kept,
        map_points: map.len(),
        ground_truth_points_mean,
        dropped_non_finite_points: pairer.dropped_non_finite(),
        labels_decide: labelled,
        build_seconds,
        crop_seconds,
        output_bytes,
    })
}
