use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, ValueEnum};

use lidar_mcap::sim::{DEFAULT_AZIMUTH_STEPS, Layout, SimulateOptions, simulate};

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum LayoutArg {
    /// sequences/NN/{velodyne,labels,calib.txt,poses.txt,times.txt}
    Semantickitti,
    /// data_3d_raw/…/velodyne_points, data_poses/…/poses.txt, calibration/
    Kitti360,
}

/// Simulate a LiDAR drive through a procedural street, written in a dataset's own layout.
///
/// A seeded street (road, sidewalks, façades, parked and moving cars, pedestrians, poles, signs,
/// trees, fences, terrain, cones) is ray cast with an HDL-64E model (64 beams, +2° to −24.8°,
/// 120 m, range noise, incidence-angle intensity, dropout) along an ego trajectory, one scan every
/// 0.1 s. SemanticKITTI output has labels (moving objects as 252/254) and KITTI's calib/poses
/// conventions; KITTI-360 output leaves some frames without a pose, as the real data does. The
/// same seed gives byte-identical files.
///
/// Example: lidar-mcap simulate sim --layout semantickitti --sequence 00 --frames 50 --seed 7
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Output dataset root.
    pub out_dir: PathBuf,
    #[arg(long, value_enum, default_value_t = LayoutArg::Semantickitti)]
    pub layout: LayoutArg,
    /// Sequence number (default 00 for SemanticKITTI, 0000 for KITTI-360).
    #[arg(long)]
    pub sequence: Option<String>,
    /// Scans to simulate, one every 0.1 s. Range: 1..=100000.
    // The street along the whole drive is generated up front and held (about 11 kB a frame):
    // 100 000 frames is 2.8 hours of driving, 20 times KITTI's longest sequence, ~1 GiB of scene.
    #[arg(long, default_value_t = 50, value_parser = super::numbers::whole::<usize>(1, 100_000))]
    pub frames: usize,
    /// Seed of the street, the drive and the sensor noise. Range: any u64.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Firings per laser per revolution (2083 ≈ the HDL-64E at 10 Hz; small values for fixtures).
    /// Range: 1..=100000 (the sensor model's limit: 6.4 M rays a scan).
    #[arg(long, default_value_t = DEFAULT_AZIMUTH_STEPS, value_parser = super::numbers::whole::<usize>(1, 100_000))]
    pub azimuth_steps: usize,
    /// Also write the static scene's surfaces sampled directly (dense_truth.bin + .label, world frame).
    #[arg(long)]
    pub dense_truth: bool,
    /// Dense truth lattice spacing, metres. Range: ≥ 0.01.
    #[arg(long, default_value_t = 0.05, value_parser = super::numbers::spacing)]
    pub dense_truth_spacing: f32,
    /// KITTI-360: give every frame a pose (the default leaves some out, as the real data does).
    #[arg(long)]
    pub no_pose_gaps: bool,
    /// Domain randomisation, drawn from --seed: rough terrain, clutter (bins, crates, bollards,
    /// bicycles, low walls), shrubs, per-laser range bias, noise and dropout, and (3 drives in 4)
    /// each firing taken from where the car was during the 0.1 s sweep. Poses stay exact.
    #[arg(long)]
    pub randomize: bool,
    /// With --randomize: give each motion-distorted scan's points in the frame of the scan's
    /// pose (a deskewed scan, as an IMU-compensated pipeline delivers it) instead of the frame
    /// the sensor had when it fired.
    #[arg(long, requires = "randomize")]
    pub deskew: bool,
    /// Write into a sequence folder that already has files (they may be left over otherwise).
    #[arg(long)]
    pub overwrite: bool,
}

pub fn run(a: SimulateArgs) -> anyhow::Result<()> {
    let (layout, sequence) = match a.layout {
        LayoutArg::Semantickitti => (
            Layout::SemanticKitti,
            a.sequence.unwrap_or_else(|| "00".into()),
        ),
        LayoutArg::Kitti360 => (
            Layout::Kitti360,
            a.sequence.unwrap_or_else(|| "0000".into()),
        ),
    };
    let options = SimulateOptions {
        out_dir: a.out_dir.clone(),
        layout,
        sequence,
        frames: a.frames,
        seed: a.seed,
        azimuth_steps: a.azimuth_steps,
        dense_truth: a.dense_truth,
        dense_truth_spacing: a.dense_truth_spacing,
        pose_gaps: !a.no_pose_gaps,
        randomize: a.randomize,
        deskew: a.deskew,
        ..Default::default()
    };
    let target = options.sequence_dir();
    if !a.overwrite && target.read_dir().is_ok_and(|mut d| d.next().is_some()) {
        anyhow::bail!(
            "{} already has files (an earlier run's scans would stay behind); remove it or pass --overwrite",
            target.display()
        );
    }
    let pb = super::progress::bar(a.frames, "simulate", "scans");
    let summary = simulate(&options, &mut |done, _| pb.set_position(done as u64))
        .with_context(|| format!("simulate into {} failed", a.out_dir.display()))?;
    pb.finish_and_clear();
    eprintln!("simulated {}", summary.line());
    if !summary.frames_without_pose.is_empty() {
        eprintln!(
            "frames without a pose (as in real KITTI-360): {:?}",
            summary.frames_without_pose
        );
    }
    if let Some(n) = summary.dense_truth_points {
        eprintln!("dense truth: {n} points");
    }
    Ok(())
}
