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
