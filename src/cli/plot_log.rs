use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

/// Redraw the loss plot of a training log (`train`, `distill` or `train-refiner`).
///
/// The training commands redraw X.loss.png (X.distill.png) at every checkpoint; this draws it from
/// the CSV at any time, e.g. for a run stopped between checkpoints. Every loss column is drawn per
/// step, faded, with its moving average over 50 steps.
///
/// Example: lidar-mcap plot-log refiner.loss.csv -o refiner.loss.png
#[derive(Debug, Args)]
pub struct PlotLogArgs {
    /// The CSV loss log.
    pub log: PathBuf,
    /// Output PNG.
    #[arg(short, long)]
    pub output: PathBuf,
}

pub fn run(a: PlotLogArgs) -> anyhow::Result<()> {
    let rows = lidar_mcap::model::training::plot::plot_log(&a.log, &a.output)
        .with_context(|| format!("plotting {}", a.log.display()))?;
    eprintln!(
        "drew {rows} steps of {} to {}",
        a.log.display(),
        a.output.display()
    );
    Ok(())
}
