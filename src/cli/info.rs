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
    #[arg(long, conflicts_with = "messages")]
    pub json: bool,
    /// List every message, one line each in file order: channel id, sequence, log time,
    /// publish time (ns) and the sha256 of its data, tab-separated.
    #[arg(long, conflicts_with = "json")]
    pub messages: bool,
    /// Read every record and check it, like `mcap doctor`: every CRC, the message indexes
    /// against their chunks, the chunk, attachment and metadata indexes and summary offsets
    /// against the records, the statistics against what was counted. Prints `ok` and exits 0,
    /// or prints each problem and exits 1.
    #[arg(long, conflicts_with_all = ["json", "messages"])]
    pub check: bool,
}

pub fn run(args: InfoArgs) -> anyhow::Result<()> {
    if args.messages {
        return list_messages(&args.file);
    }
    if args.check {
        return check(&args.file);
    }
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
            "messages:  {} in {} chunks, {} attachments (read from the data section: the \
             summary section lacks some records)",
            s.messages,
            s.chunks,
            s.attachments
        );
    }
    match (s.start_time_ns, s.end_time_ns) {
        (Some(start), Some(end)) => outln!(
            "time:      {:.9} .. {:.9} s ({:.3} s)",
            start as f64 / 1e9,
            end as f64 / 1e9,
            s.duration_s
        ),
        _ => outln!("time:      (no messages)"),
    }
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

/// `info --check`: `ok`, or every problem (the last one as the error, so the exit status is 1).
fn check(path: &std::path::Path) -> anyhow::Result<()> {
    let report = lidar_mcap::mcap_io::check::check_file(path)?;
    let name = path.display();
    let Some((last, rest)) = report.problems.split_last() else {
        outln!("ok");
        return Ok(());
    };
    for problem in rest {
        eprintln!("error: {name}: {problem}");
    }
    anyhow::bail!("{name}: {last}")
}

/// `info --messages`: every message in file order, streamed (one chunk in memory at a time).
fn list_messages(path: &std::path::Path) -> anyhow::Result<()> {
    use lidar_mcap::mcap_io::{InputEvent, McapInput};
    let mut input = McapInput::open(path)?;
    while let Some(event) = input.next_event() {
        if let InputEvent::Message { header, data, .. } = event? {
            outln!(
                "{}\t{}\t{}\t{}\t{}",
                header.channel_id,
                header.sequence,
                header.log_time,
                header.publish_time,
                lidar_mcap::input::hex_sha256(&data)
            );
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
