//! A synthetic driving world whose output has the *format* of the real datasets, so the same
//! ingest path, map builder and model consume it: our training set, fixtures and test oracle.
//!
//! Data flow: `scene` generates a seeded street along the whole drive (ground mesh, façades,
//! parked cars, poles, signs, trees, fences, cones; moving cars and pedestrians in `actors`);
//! `trajectory` drives the ego vehicle along it; [`sensor`] casts an HDL-64E sweep per scan
//! against parry3d `Bvh`s of all parts (`world`); [`layout`] writes the SemanticKITTI or
//! KITTI-360 folder tree; `dense` optionally samples the static surfaces as an oracle map.
//!
//! ```no_run
//! use lidar_mcap::sim::{Layout, SimulateOptions, simulate};
//! let options = SimulateOptions {
//!     out_dir: "out".into(),
//!     layout: Layout::SemanticKitti,
//!     frames: 50,
//!     seed: 7,
//!     ..Default::default()
//! };
//! let summary = simulate(&options, &mut |done, total| eprintln!("{done}/{total}"))?;
//! println!("{}", summary.line());
//! # Ok::<(), lidar_mcap::Error>(())
//! ```

mod actors;
mod benchmark;
mod clutter;
mod dense;
pub mod domain;
pub mod layout;
mod scene;
pub mod sensor;
mod street;
mod trajectory;
mod world;

use std::path::PathBuf;
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::geometry::Pose;
pub use benchmark::benchmark;
use layout::{Kitti360Writer, SemanticKittiWriter};
use scene::{Scene, stream_seed};
pub use sensor::{DEFAULT_AZIMUTH_STEPS, Hdl64e, SensorScan};
use trajectory::EgoMotion;
pub use trajectory::MOUNTING_HEIGHT;
use world::PartSet;

/// SemanticKITTI label ids of the classes the simulator produces.
pub mod semantic {
    pub const CAR: u16 = 10;
    pub const BICYCLE: u16 = 11;
    pub const PERSON: u16 = 30;
    pub const ROAD: u16 = 40;
    pub const PARKING: u16 = 44;
    pub const SIDEWALK: u16 = 48;
    pub const BUILDING: u16 = 50;
    pub const FENCE: u16 = 51;
    pub const VEGETATION: u16 = 70;
    pub const TRUNK: u16 = 71;
    pub const TERRAIN: u16 = 72;
    pub const POLE: u16 = 80;
    pub const TRAFFIC_SIGN: u16 = 81;
    pub const OTHER_OBJECT: u16 = 99;
    pub const MOVING_CAR: u16 = 252;
    pub const MOVING_PERSON: u16 = 254;
}

/// Which dataset's folder tree to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Layout {
    /// `sequences/NN/{velodyne, labels, calib.txt, poses.txt, times.txt}`.
    #[default]
    SemanticKitti,
    /// `data_3d_raw/`, `data_poses/`, `calibration/` of KITTI-360 (no labels).
    Kitti360,
}

/// What to simulate and where to write it.
#[derive(Debug, Clone)]
pub struct SimulateOptions {
    pub out_dir: PathBuf,
    pub layout: Layout,
    /// Sequence number: "00" for SemanticKITTI, "0000" for KITTI-360 (zero-padded to four).
    pub sequence: String,
    pub frames: usize,
    pub seed: u64,
    /// Firings per laser per turn; 2083 is the HDL-64E at 10 Hz, small values make small fixtures.
    pub azimuth_steps: usize,
    /// Also write the static scene's surfaces sampled directly (`dense_truth.bin` + `.label`).
    pub dense_truth: bool,
    /// Lattice spacing of the dense ground truth, metres.
    pub dense_truth_spacing: f32,
    /// Dense ground truth covers surfaces within this horizontal distance of a scan, metres.
    pub dense_truth_radius: f64,
    /// Nominal time between scans, seconds (each scan jitters by up to ±0.5 ms).
    pub scan_period_secs: f64,
    /// KITTI-360 only: leave some frames without a pose, as the real `poses.txt` does (see
    /// [`layout::kitti360_pose_omitted`]).
    pub pose_gaps: bool,
    /// Domain randomisation ([`domain::Domain`]): rough terrain, clutter, shrubs, per-laser
    /// errors and motion distortion drawn from the seed.
    pub randomize: bool,
    /// With `randomize`, motion-distorted sweeps give their points in the scan pose's frame.
    pub deskew: bool,
}

impl Default for SimulateOptions {
    fn default() -> Self {
        Self {
            out_dir: PathBuf::from("simulated"),
            layout: Layout::SemanticKitti,
            sequence: "00".to_string(),
            frames: 50,
            seed: 7,
            azimuth_steps: DEFAULT_AZIMUTH_STEPS,
            dense_truth: false,
            dense_truth_spacing: 0.05,
            dense_truth_radius: 40.0,
            scan_period_secs: 0.1,
            pose_gaps: true,
            randomize: false,
            deskew: false,
        }
    }
}

/// What `simulate` did.
#[derive(Debug, Clone)]
pub struct SimulateSummary {
    pub frames: usize,
    pub points_per_scan_mean: f64,
    pub points_per_scan_min: usize,
    pub points_per_scan_max: usize,
    /// Wall-clock seconds per scan of the scan loop (ray casting, sensor model, writing).
    pub seconds_per_scan: f64,
    /// Seconds spent generating the scene and the trajectory.
    pub scene_secs: f64,
    /// Seconds of the whole call.
    pub total_secs: f64,
    /// Primitive shapes in the static scene's hierarchy.
    pub scene_parts: usize,
    /// Points of the dense ground truth, when it was written.
    pub dense_truth_points: Option<usize>,
    /// KITTI-360 frames written without a pose.
    pub frames_without_pose: Vec<usize>,
    /// Every file written.
    pub files: Vec<PathBuf>,
}

impl SimulateSummary {
    /// The one-line summary the CLI prints.
    pub fn line(&self) -> String {
        format!(
            "{} scans, {:.0} points per scan ({}..{}), {:.3} s per scan, {:.2} s total",
            self.frames,
            self.points_per_scan_mean,
            self.points_per_scan_min,
            self.points_per_scan_max,
            self.seconds_per_scan,
            self.total_secs
        )
    }
}

/// Static hierarchies over the parts near one stretch of the street (see [`Simulation::scan`]).
#[derive(Debug)]
struct StaticWindow {
    key: i64,
    objects: PartSet,
    ground: PartSet,
}

/// Length of street between two rebuilds of the static hierarchies, metres of arc length.
const WINDOW_STEP: f64 = 50.0;
/// How far beyond its stretch a window reaches along the street. The street turns by at most 0.7
/// rad either way, so a point 200 m further along it (plus the ground's 45 m half width) is more
/// than the sensor's 120 m away.
const WINDOW_MARGIN: f64 = 200.0;

/// A planned drive through a generated scene: everything needed to produce any scan on demand.
#[derive(Debug)]
pub struct Simulation {
    scene: Scene,
    /// The static hierarchies of the stretch the last scan was in. A long drive's scene has
    /// hundreds of thousands of parts; casting against only those near the ego vehicle keeps a
    /// sweep's cost independent of the sequence length.
    window: std::sync::Mutex<Option<std::sync::Arc<StaticWindow>>>,
    motion: EgoMotion,
    sensor: Hdl64e,
    seed: u64,
    timestamps_secs: Vec<f64>,
    world_from_lidar: Vec<Pose>,
    /// How each sweep moves with the car (a randomised drive): `Some(deskewed)`.
    motion_distortion: Option<bool>,
}

impl Simulation {
    /// Plans the drive and generates the scene along it.
    pub fn new(
        seed: u64,
        frames: usize,
        azimuth_steps: usize,
        scan_period_secs: f64,
    ) -> Result<Self> {
        Self::in_domain(seed, frames, azimuth_steps, scan_period_secs, None)
    }

    /// [`Simulation::new`] in a randomised `domain` (`None`: the plain simulator).
    pub fn in_domain(
        seed: u64,
        frames: usize,
        azimuth_steps: usize,
        scan_period_secs: f64,
        domain: Option<&domain::Domain>,
    ) -> Result<Self> {
        if frames == 0 {
            return Err(Error::invalid("simulate needs at least one frame"));
        }
        if !(scan_period_secs > 0.001 && scan_period_secs < 10.0) {
            return Err(Error::invalid(format!(
                "scan period must be in 0.001..10 s, got {scan_period_secs}"
            )));
        }
        let mut sensor = Hdl64e::kitti(azimuth_steps)?;
        sensor.beam_errors = domain.map(|d| d.beam_errors.clone());
        let motion = EgoMotion::random(&mut ChaCha8Rng::seed_from_u64(stream_seed(seed, 100)));
        let timestamps_secs = trajectory::scan_timestamps(
            &mut ChaCha8Rng::seed_from_u64(stream_seed(seed, 101)),
            frames,
            scan_period_secs,
        );
        let duration = timestamps_secs.last().copied().unwrap_or(0.0);
        let scene = scene::generate(
            seed,
            motion.s_at(0.0),
            motion.s_at(duration),
            duration,
            domain,
        );
        let world_from_lidar = timestamps_secs
            .iter()
            .map(|&t| motion.world_from_lidar(&scene.street, t))
            .collect();
        Ok(Self {
            scene,
            window: std::sync::Mutex::new(None),
            motion,
            sensor,
            seed,
            timestamps_secs,
            world_from_lidar,
            motion_distortion: domain.filter(|d| d.motion_distortion).map(|d| d.deskewed),
        })
    }

    pub fn frames(&self) -> usize {
        self.timestamps_secs.len()
    }

    pub fn sensor(&self) -> &Hdl64e {
        &self.sensor
    }

    /// Scan timestamps, seconds from the first scan.
    pub fn timestamps_secs(&self) -> &[f64] {
        &self.timestamps_secs
    }

    /// LiDAR poses in the simulation's own world frame (z up, the drive starting near the origin).
    pub fn world_from_lidar(&self) -> &[Pose] {
        &self.world_from_lidar
    }

    /// Primitive shapes in the static scene.
    pub fn scene_parts(&self) -> usize {
        self.scene.ground.len() + self.scene.objects.len()
    }

    /// The static hierarchies for an ego vehicle at arc length `s`, rebuilt when it enters a new
    /// `WINDOW_STEP` stretch (a few milliseconds every ~50 scans).
    fn static_window(&self, s: f64) -> std::sync::Arc<StaticWindow> {
        let key = (s / WINDOW_STEP).floor() as i64;
        let mut cached = self
            .window
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(window) = cached.as_ref().filter(|w| w.key == key) {
            return window.clone();
        }
        let (lo, hi) = (
            key as f64 * WINDOW_STEP - WINDOW_MARGIN,
            (key + 1) as f64 * WINDOW_STEP + WINDOW_MARGIN,
        );
        let window = std::sync::Arc::new(StaticWindow {
            key,
            objects: self.scene.objects.window(lo, hi),
            ground: self.scene.ground.window(lo, hi),
        });
        *cached = Some(window.clone());
        window
    }

    /// Scan `index` in the sensor frame, with moving actors placed at its timestamp.
    pub fn scan(&self, index: usize) -> Result<SensorScan> {
        let (Some(&time), Some(pose)) = (
            self.timestamps_secs.get(index),
            self.world_from_lidar.get(index),
        ) else {
            return Err(Error::invalid(format!(
                "scan {index} is beyond the {} planned",
                self.frames()
            )));
        };
        let position = pose.translation();
        let window = self.static_window(self.motion.s_at(time));
        let dynamics = actors::moving_parts(
            &self.scene.actors,
            &self.scene.street,
            time,
            self.motion.s_at(time),
            (position.x, position.y),
            f64::from(self.sensor.max_range) + 10.0,
        );
        let motion = self.motion_distortion.map(|deskewed| sensor::SweepMotion {
            displacement: self.sweep_displacement(time, pose),
            deskewed,
        });
        Ok(self.sensor.sweep_moving(
            &[&dynamics, &window.objects, &window.ground],
            pose,
            stream_seed(self.seed, 1000 + index as u64),
            motion,
        ))
    }

    /// How far the sensor moves during the sweep around `time`, in the frame of its `pose` then.
    fn sweep_displacement(&self, time: f64, pose: &Pose) -> [f32; 3] {
        let half = 0.05;
        let start = self
            .motion
            .world_from_lidar(&self.scene.street, time - half);
        let end = self
            .motion
            .world_from_lidar(&self.scene.street, time + half);
        let world = end.translation() - start.translation();
        let local = pose.rotation_matrix().transpose() * world;
        [local.x as f32, local.y as f32, local.z as f32]
    }

    /// The dense ground truth in the simulation's world frame.
    pub fn dense_truth(&self, spacing: f32, radius: f64) -> Result<SensorScan> {
        if !(0.005..=10.0).contains(&spacing) {
            return Err(Error::invalid(format!(
                "dense truth spacing must be in 0.005..10 m, got {spacing}"
            )));
        }
        if !(radius > 0.0 && radius <= 1000.0) {
            return Err(Error::invalid(format!(
                "dense truth radius must be in 0..1000 m, got {radius}"
            )));
        }
        let (ground, objects) = (self.scene.ground.all(), self.scene.objects.all());
        Ok(dense::sample(
            &[&ground, &objects],
            &self.sensor,
            &self.world_from_lidar,
            spacing,
            radius,
        ))
    }
}

fn check_sequence(sequence: &str) -> Result<()> {
    if sequence.is_empty() || sequence.len() > 4 || !sequence.bytes().all(|b| b.is_ascii_digit()) {
        return Err(Error::invalid(format!(
            "sequence must be 1-4 digits (\"00\", \"0000\"), got {sequence:?}"
        )));
    }
    Ok(())
}

fn transform_cloud(cloud: &mut SensorScan, target_from_world: &Pose) {
    for point in &mut cloud.points {
        let moved = target_from_world.transform_point([point[0], point[1], point[2]]);
        point[..3].copy_from_slice(&moved);
    }
}

/// The layout being written.
enum Writer {
    SemanticKitti(SemanticKittiWriter),
    Kitti360(Kitti360Writer),
}

impl SimulateOptions {
    /// The folder the sequence's files go to (`OUT/sequences/00`, `OUT/data_3d_raw/..._drive_0000_sync`).
    pub fn sequence_dir(&self) -> PathBuf {
        match self.layout {
            Layout::SemanticKitti => self.out_dir.join("sequences").join(&self.sequence),
            Layout::Kitti360 => self
                .out_dir
                .join("data_3d_raw")
                .join(crate::dataset::kitti360::drive_name(&self.sequence)),
        }
    }
}

/// Simulates `opts.frames` scans and writes them in `opts.layout`, calling `on_scan(done, total)`
/// after each scan. A failed run removes the folders it created, so it leaves no half-written
/// sequence behind.
pub fn simulate(
    opts: &SimulateOptions,
    on_scan: &mut dyn FnMut(usize, usize),
) -> Result<SimulateSummary> {
    // The outermost folder this run creates: the output folder itself, or the sequence folder
    // inside an existing dataset root.
    let created = if !opts.out_dir.exists() {
        Some(opts.out_dir.clone())
    } else {
        let dir = opts.sequence_dir();
        (!dir.exists()).then_some(dir)
    };
    let result = simulate_into(opts, on_scan);
    if result.is_err()
        && let Some(dir) = created
    {
        let _ = std::fs::remove_dir_all(dir);
    }
    result
}

fn simulate_into(
    opts: &SimulateOptions,
    on_scan: &mut dyn FnMut(usize, usize),
) -> Result<SimulateSummary> {
    let start = Instant::now();
    check_sequence(&opts.sequence)?;
    if opts.dense_truth
        && !(opts.dense_truth_spacing.is_finite() && opts.dense_truth_spacing >= 0.01)
    {
        return Err(Error::invalid(format!(
            "--dense-truth-spacing {}: must be a finite spacing of at least 0.01 m",
            opts.dense_truth_spacing
        )));
    }
    let domain = opts.randomize.then(|| domain::Domain {
        deskewed: opts.deskew,
        ..domain::Domain::draw(opts.seed)
    });
    let simulation = Simulation::in_domain(
        opts.seed,
        opts.frames,
        opts.azimuth_steps,
        opts.scan_period_secs,
        domain.as_ref(),
    )?;
    let scene_secs = start.elapsed().as_secs_f64();
    let mut writer = match opts.layout {
        Layout::SemanticKitti => {
            Writer::SemanticKitti(SemanticKittiWriter::create(&opts.out_dir, &opts.sequence)?)
        }
        Layout::Kitti360 => Writer::Kitti360(
            Kitti360Writer::create(&opts.out_dir, &opts.sequence)?.with_pose_gaps(opts.pose_gaps),
        ),
    };
    let loop_start = Instant::now();
    let (mut total_points, mut min_points, mut max_points) = (0usize, usize::MAX, 0usize);
    for index in 0..simulation.frames() {
        let scan = simulation.scan(index)?;
        total_points += scan.points.len();
        min_points = min_points.min(scan.points.len());
        max_points = max_points.max(scan.points.len());
        match &mut writer {
            Writer::SemanticKitti(w) => w.write_scan(index, &scan)?,
            Writer::Kitti360(w) => w.write_scan(index, &scan)?,
        }
        on_scan(index + 1, simulation.frames());
    }
    let seconds_per_scan = loop_start.elapsed().as_secs_f64() / simulation.frames() as f64;
    let mut dense_truth_points = None;
    if opts.dense_truth {
        let mut cloud =
            simulation.dense_truth(opts.dense_truth_spacing, opts.dense_truth_radius)?;
        dense_truth_points = Some(cloud.points.len());
        match &mut writer {
            Writer::SemanticKitti(w) => {
                let first_from_world = simulation.world_from_lidar[0]
                    .inverse()
                    .ok_or_else(|| Error::invalid("first LiDAR pose is singular"))?;
                transform_cloud(&mut cloud, &first_from_world);
                w.write_cloud("dense_truth", &cloud)?;
            }
            Writer::Kitti360(w) => {
                transform_cloud(&mut cloud, &layout::kitti360_world_from_simulation());
                w.write_cloud("dense_truth", &cloud)?;
            }
        }
    }
    let (files, frames_without_pose) = match writer {
        Writer::SemanticKitti(w) => (
            w.finish(&simulation.world_from_lidar, &simulation.timestamps_secs)?,
            Vec::new(),
        ),
        Writer::Kitti360(w) => {
            let omitted = w.omitted_frames(simulation.frames());
            (
                w.finish(&simulation.world_from_lidar, &simulation.timestamps_secs)?,
                omitted,
            )
        }
    };
    Ok(SimulateSummary {
        frames: simulation.frames(),
        points_per_scan_mean: total_points as f64 / simulation.frames() as f64,
        points_per_scan_min: min_points,
        points_per_scan_max: max_points,
        seconds_per_scan,
        scene_secs,
        total_secs: start.elapsed().as_secs_f64(),
        scene_parts: simulation.scene_parts(),
        dense_truth_points,
        frames_without_pose,
        files,
    })
}

#[cfg(test)]
mod tests;
