use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use lidar_mcap::stages::merge::{MergeOptions, run_merge};

/// Merge the shards of a sharded `complete` back into one file.
///
/// Each shard is the output of `complete IN SHARD --scans A..B --new-channels-only` on the same
/// input. The output holds every input record, in the input's order, with each shard message
/// right after the scan it completes, and one lidar-mcap.completion record: with the same seed
/// and flags it is the file the unsharded `complete IN OUT` writes, byte for byte. Refused, with
/// no output: a shard of another input (each records its input's summary hash), shards of
/// different runs, overlapping shards, scans no shard covers (unless --allow-gaps), and a shard
/// that fails its CRCs.
///
/// Example: lidar-mcap merge 00-map.mcap shard-0.mcap shard-1.mcap shard-2.mcap -o 00-completed.mcap
#[derive(Debug, Args)]
pub struct MergeArgs {
    /// The input the shards were made of.
    pub input: PathBuf,
    /// Shards, in any order.
    #[arg(required = true)]
    pub shards: Vec<PathBuf>,
    /// Output MCAP.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Accept shards that leave scans uncovered (those scans get no completion).
    #[arg(long)]
    pub allow_gaps: bool,
}

pub fn run(a: MergeArgs) -> anyhow::Result<()> {
    let options = MergeOptions {
        allow_gaps: a.allow_gaps,
        ..Default::default()
    };
    let summary = run_merge(&a.input, &a.shards, &a.output, &options).with_context(|| {
        format!(
            "merge {} + {} shards → {} failed; no output written",
            a.input.display(),
            a.shards.len(),
            a.output.display()
        )
    })?;
    eprintln!(
        "merged {} shards ({} completed scans of {}, {} messages) into {} ({:.2} MB)",
        summary.shards,
        summary.scans,
        summary.input_scans,
        summary.shard_messages,
        a.output.display(),
        summary.output_bytes as f64 / 1e6
    );
    Ok(())
}
