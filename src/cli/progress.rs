//! Progress bars on stderr (hidden when stderr is not a terminal, e.g. in CI logs).

use indicatif::{ProgressBar, ProgressStyle};

/// A bar counting `total` items of `unit` ("scans").
pub fn bar(total: usize, what: &str, unit: &str) -> ProgressBar {
    let pb = ProgressBar::new(total as u64);
    let template = format!(
        "{{spinner}} {what} [{{bar:40}}] {{pos}}/{{len}} {unit} {{per_sec}} eta {{eta}} {{msg}}"
    );
    pb.set_style(
        ProgressStyle::with_template(&template).unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb
}

/// Messages on `topic` according to the file's summary (0 if unknown: the bar then just counts).
pub fn messages_on(path: &std::path::Path, topic: &str) -> usize {
    lidar_mcap::stages::info::summarize(path)
        .ok()
        .and_then(|s| {
            s.channels
                .iter()
                .find(|c| c.topic == topic)
                .map(|c| c.messages as usize)
        })
        .unwrap_or(0)
}
