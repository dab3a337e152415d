use super::output::outln;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Context;
use clap::Args;

/// The rerun blueprint shipped with the tool (viewer/lidar-mcap.rbl): a 3D view with target frame
/// `world` plus a sensor-frame view of scan and completion.
const BLUEPRINT: &[u8] = include_bytes!("../../viewer/lidar-mcap.rbl");
/// The blueprint for ROS 2 logs (viewer/lidar-mcap-ros2.rbl): every entity, target frame `map`.
const ROS2_BLUEPRINT: &[u8] = include_bytes!("../../viewer/lidar-mcap-ros2.rbl");
/// Blueprints apply to recordings of this application id.
const APPLICATION_ID: &str = "lidar-mcap";

/// Open an MCAP file in rerun with the lidar-mcap blueprint.
///
/// Converts FILE.mcap to FILE.rrd (`rerun mcap convert --application-id lidar-mcap`), writes the
/// blueprint next to it as FILE.rbl (target frame `world`; `map` for a ROS 2 log with tf2), and launches `rerun FILE.rrd FILE.rbl`. Without rerun on the
/// PATH (pip install rerun-sdk) it prints the exact commands instead. For Foxglove, open the MCAP
/// directly and import viewer/foxglove-layout.json.
///
/// Example: lidar-mcap view 00-completed.mcap
#[derive(Debug, Args)]
pub struct ViewArgs {
    /// The MCAP file to view.
    pub file: PathBuf,
    /// Where to write the .rrd (default: next to the input).
    #[arg(long)]
    pub rrd: Option<PathBuf>,
    /// Convert and write the blueprint, but do not start the viewer.
    #[arg(long)]
    pub no_launch: bool,
    /// The rerun executable.
    #[arg(long, default_value = "rerun")]
    pub rerun: String,
}

fn on_path(exe: &str) -> bool {
    if exe.contains('/') {
        return Path::new(exe).is_file();
    }
    std::env::var_os("PATH")
        .is_some_and(|paths| std::env::split_paths(&paths).any(|d| d.join(exe).is_file()))
}

pub fn run(a: ViewArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.file.is_file(), "{}: no such file", a.file.display());
    let rrd = a
        .rrd
        .clone()
        .unwrap_or_else(|| a.file.with_extension("rrd"));
    let rbl = rrd.with_extension("rbl");
    let convert = format!(
        "{} mcap convert {} --application-id {APPLICATION_ID} -o {}",
        a.rerun,
        a.file.display(),
        rrd.display()
    );
    let open = format!("{} {} {}", a.rerun, rrd.display(), rbl.display());
    // A ROS 2 log (tf2 transforms) gets the blueprint whose target frame is `map`.
    let is_ros2 = lidar_mcap::mcap_io::summary::read_summary(&a.file)?.is_some_and(|s| {
        s.schemas
            .values()
            .any(|schema| schema.name == lidar_mcap::mcap_io::ros2::TF_MESSAGE_SCHEMA)
    });
    lidar_mcap::atomic::write_file(&rbl, if is_ros2 { ROS2_BLUEPRINT } else { BLUEPRINT })?;
    if !on_path(&a.rerun) {
        outln!(
            "rerun is not installed; with `pip install rerun-sdk==0.41.0`, run:\n  {convert}\n  {open}"
        );
        outln!("(blueprint written to {})", rbl.display());
        return Ok(());
    }
    let status = Command::new(&a.rerun)
        .args(["mcap", "convert"])
        .arg(&a.file)
        .args(["--application-id", APPLICATION_ID, "-o"])
        .arg(&rrd)
        .status()
        .with_context(|| format!("running {convert}"))?;
    anyhow::ensure!(status.success(), "`{convert}` failed ({status})");
    eprintln!("wrote {} and {}", rrd.display(), rbl.display());
    if a.no_launch {
        outln!("{open}");
        return Ok(());
    }
    let status = Command::new(&a.rerun)
        .arg(&rrd)
        .arg(&rbl)
        .status()
        .with_context(|| format!("running {open}"))?;
    anyhow::ensure!(status.success(), "`{open}` exited with {status}");
    Ok(())
}
