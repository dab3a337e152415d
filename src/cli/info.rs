use super::output::outln;
use std::path::PathBuf;

use clap::Args;
use std::collections::BTreeMap;

use lidar_mcap::mcap_io::records::{
    CompletionRecord, DatasetRecord, EvalRecord, MapRecord, MetadataRecord, ordered_entries,
};
use lidar_mcap::mcap_io::summary::summarize;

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
        outln!("{}", serde_json::to_string_pretty(&s)?);
        return Ok(());
    }
    outln!("file:      {} ({:.2} MB)", s.path, s.bytes as f64 / 1e6);
    if s.indexed {
        outln!(
            "messages:  {} in {} chunks, {} attachments",
            s.messages,
            s.chunks,
            s.attachments
        );
    } else {
        outln!(
            "messages:  {}, {} attachments (no summary section: counted in one pass)",
            s.messages,
            s.attachments
        );
    }
    outln!(
        "time:      {:.9} .. {:.9} s ({:.3} s)",
        s.start_time_ns as f64 / 1e9,
        s.end_time_ns as f64 / 1e9,
        s.duration_s
    );
    outln!("channels:");
    for c in &s.channels {
        outln!(
            "  {:>3} {:<28} {:>7} msgs  {} ({})",
            c.id,
            c.topic,
            c.messages,
            c.schema,
            c.message_encoding
        );
    }
    for (name, values) in &s.metadata {
        outln!("metadata {name}:");
        for (k, v) in record_entries(name, values) {
            outln!("  {k} = {v}");
        }
    }
    Ok(())
}

/// A record's entries in the order its struct declares them (the order a reader wants: what
/// ran, its settings, then its results); other records, or ones that do not parse, in name
/// order.
fn record_entries(name: &str, values: &BTreeMap<String, String>) -> Vec<(String, String)> {
    let ordered = match name {
        DatasetRecord::NAME => ordered_entries::<DatasetRecord>(values),
        MapRecord::NAME => ordered_entries::<MapRecord>(values),
        CompletionRecord::NAME => ordered_entries::<CompletionRecord>(values),
        EvalRecord::NAME => ordered_entries::<EvalRecord>(values),
        _ => None,
    };
    ordered.unwrap_or_else(|| values.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
}
