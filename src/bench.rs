//! Benchmark rows printed by `lidar-mcap bench`. Every timing is the median of several runs, and
//! each table carries its baseline measured in the same run, because the machines are noisy.

use std::time::Instant;

/// One line of a benchmark table.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchRow {
    /// What was measured ("ingest 6 real scans", "raw read of the same files").
    pub name: String,
    /// Median of `runs`, in `unit`.
    pub median: f64,
    pub unit: String,
    /// Every run, in `unit`.
    pub runs: Vec<f64>,
    /// Free text: sizes, ratios against the baseline row, peak RSS.
    pub note: String,
}

impl BenchRow {
    pub fn new(
        name: impl Into<String>,
        unit: impl Into<String>,
        runs: Vec<f64>,
        note: impl Into<String>,
    ) -> Self {
        Self {
            name: name.into(),
            median: median(&runs),
            unit: unit.into(),
            runs,
            note: note.into(),
        }
    }
}

/// Median of a non-empty slice (NaN for an empty one).
pub fn median(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    if n % 2 == 1 {
        sorted[n / 2]
    } else {
        0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
    }
}

/// Runs `f` `runs` times and returns the wall-clock seconds of each run.
pub fn time_runs<T>(runs: usize, mut f: impl FnMut() -> T) -> (Vec<f64>, Option<T>) {
    let mut seconds = Vec::with_capacity(runs);
    let mut last = None;
    for _ in 0..runs {
        let start = Instant::now();
        let value = f();
        seconds.push(start.elapsed().as_secs_f64());
        last = Some(value);
    }
    (seconds, last)
}

/// Peak resident set size of this process in MiB (Linux `VmHWM`), if the kernel reports it.
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}
