use std::path::PathBuf;

use clap::Args;
use lidar_mcap::stages::info::summarize;

#[derive(Debug, Args)]
pub struct InfoArgs {
    /// The MCAP file.
    pub file: PathBuf,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: InfoArgs) -> anyhow::Result<()> {
    let s = summarize(&args.file)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
        return Ok(());
    }
    println!("file:      {} ({:.2} MB)", s.path, s.bytes as f64 / 1e6);
    println!(
        "messages:  {} in {} chunks, {} attachments",
        s.messages, s.chunks, s.attachments
    );
    println!(
        "time:      {:.9} .. {:.9} s ({:.3} s)",
        s.start_time_ns as f64 / 1e9,
        s.end_time_ns as f64 / 1e9,
        s.duration_s
    );
    println!("channels:");
    for c in &s.channels {
        println!(
            "  {:>3} {:<28} {:>7} msgs  {} ({})",
            c.id, c.topic, c.messages, c.schema, c.message_encoding
        );
    }
    for (name, values) in &s.metadata {
        println!("metadata {name}:");
        for (k, v) in values {
            println!("  {k} = {v}");
        }
    }
    Ok(())
}
