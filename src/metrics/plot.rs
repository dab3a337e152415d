//! PNG plots of evaluation results (plotters, bitmap backend, text through fontconfig): per-scan
//! Chamfer distance over time beside a histogram of nearest-neighbour distances, and a
//! comparison of runs (CD against seconds per scan, the paper's Fig. 2).
//!
//! Text needs a system font that fontconfig can find (Debian: `fontconfig` and
//! `fonts-dejavu-core`; building needs `libfontconfig1-dev`).

use std::path::Path;

use plotters::prelude::*;

use crate::error::{Error, Result};

/// Width of one histogram bin, metres.
pub const HISTOGRAM_BIN_WIDTH: f64 = 0.02;
/// Bins of [`DistanceHistogram`]; distances beyond `BINS × width` (2 m) are counted apart.
pub const HISTOGRAM_BIN_COUNT: usize = 100;

/// Counts of nearest-neighbour distances in 2 cm bins up to 2 m, plus the count beyond. A
/// sequence keeps this instead of every distance of every scan (124k per scan).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DistanceHistogram {
    pub counts: Vec<u64>,
    /// Distances of 2 m or more.
    pub beyond: u64,
}

impl Default for DistanceHistogram {
    fn default() -> Self {
        Self {
            counts: vec![0; HISTOGRAM_BIN_COUNT],
            beyond: 0,
        }
    }
}

impl DistanceHistogram {
    /// The histogram of `distances` (metres; NaN is counted as beyond).
    pub fn from_distances(distances: &[f64]) -> Self {
        let mut histogram = Self::default();
        histogram.add(distances);
        histogram
    }

    pub fn add(&mut self, distances: &[f64]) {
        for &d in distances {
            let bin = (d / HISTOGRAM_BIN_WIDTH).floor();
            if bin >= 0.0 && bin < HISTOGRAM_BIN_COUNT as f64 {
                self.counts[bin as usize] += 1;
            } else {
                self.beyond += 1;
            }
        }
    }

    pub fn merge(&mut self, other: &DistanceHistogram) {
        for (c, o) in self.counts.iter_mut().zip(&other.counts) {
            *c += o;
        }
        self.beyond += other.beyond;
    }

    /// All distances counted.
    pub fn total(&self) -> u64 {
        self.counts.iter().sum::<u64>() + self.beyond
    }
}

/// One run in a comparison plot: a method (`series`, e.g. "ScoreLiDAR") at one setting
/// (`label`, e.g. "4 steps") with its mean time per scan and mean Chamfer distance.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunPoint {
    pub series: String,
    pub label: String,
    pub seconds_per_scan: f64,
    pub cd: f64,
}

fn plot_error(path: &Path, error: impl std::fmt::Display) -> Error {
    Error::io(path, std::io::Error::other(format!("plot: {error}")))
}

/// `lo..hi` widened by 5% (and made non-empty) so that points do not sit on the frame.
fn padded_range(lo: f64, hi: f64) -> std::ops::Range<f64> {
    let span = if hi > lo {
        hi - lo
    } else {
        lo.abs().max(1.0) * 0.1
    };
    (lo - 0.05 * span)..(hi + 0.05 * span)
}

fn finite_bounds(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values.filter(|v| v.is_finite()).fold(None, |acc, v| {
        Some(acc.map_or((v, v), |(lo, hi): (f64, f64)| (lo.min(v), hi.max(v))))
    })
}

/// Writes a 1200×500 PNG: per-scan Chamfer distance against time (left) and the histogram of
/// nearest-neighbour distances (right). `timestamps_secs` and `cd` pair up per scan.
pub fn plot_scans(
    path: &Path,
    timestamps_secs: &[f64],
    cd: &[f64],
    distances: &DistanceHistogram,
) -> Result<()> {
    crate::atomic::with_temp_file(path, |tmp| {
        draw_scans(tmp, path, timestamps_secs, cd, distances)
    })
}

/// [`plot_scans`] into `tmp`; errors name `path`.
fn draw_scans(
    tmp: &Path,
    path: &Path,
    timestamps_secs: &[f64],
    cd: &[f64],
    distances: &DistanceHistogram,
) -> Result<()> {
    if timestamps_secs.len() != cd.len() || cd.is_empty() {
        return Err(Error::invalid(format!(
            "plot: need one CD per timestamp and at least one scan, got {} timestamps and {} values",
            timestamps_secs.len(),
            cd.len()
        )));
    }
    let (t0, t1) = finite_bounds(timestamps_secs.iter().copied())
        .ok_or_else(|| Error::invalid("plot: no finite timestamps"))?;
    let (c0, c1) = finite_bounds(cd.iter().copied())
        .ok_or_else(|| Error::invalid("plot: no finite CD values"))?;
    let err = |e| plot_error(path, e);
    let root = BitMapBackend::new(tmp, (1200, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (left, right) = root.split_horizontally(600);

    let mut chart = ChartBuilder::on(&left)
        .caption("Chamfer distance per scan", ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(65)
        .build_cartesian_2d(padded_range(t0, t1), padded_range(c0.min(0.0), c1))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("CD (m)")
        .draw()
        .map_err(err)?;
    let series: Vec<(f64, f64)> = timestamps_secs
        .iter()
        .copied()
        .zip(cd.iter().copied())
        .collect();
    chart
        .draw_series(LineSeries::new(
            series.iter().copied(),
            BLUE.stroke_width(2),
        ))
        .map_err(err)?;
    chart
        .draw_series(
            series
                .iter()
                .map(|&(t, c)| Circle::new((t, c), 3, BLUE.filled())),
        )
        .map_err(err)?;

    let peak = distances.counts.iter().copied().max().unwrap_or(0).max(1) as f64;
    let mut histogram = ChartBuilder::on(&right)
        .caption(
            format!(
                "Nearest-neighbour distances ({} beyond 2 m)",
                distances.beyond
            ),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(75)
        .build_cartesian_2d(
            0.0..HISTOGRAM_BIN_WIDTH * HISTOGRAM_BIN_COUNT as f64,
            0.0..peak * 1.05,
        )
        .map_err(err)?;
    histogram
        .configure_mesh()
        .x_desc("distance (m)")
        .y_desc("points")
        .y_label_formatter(&|v| format!("{v:.0}"))
        .draw()
        .map_err(err)?;
    histogram
        .draw_series(distances.counts.iter().enumerate().map(|(i, &count)| {
            let x0 = i as f64 * HISTOGRAM_BIN_WIDTH;
            Rectangle::new(
                [(x0, 0.0), (x0 + HISTOGRAM_BIN_WIDTH, count as f64)],
                RED.mix(0.7).filled(),
            )
        }))
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Writes an 800×600 PNG comparing runs: Chamfer distance against seconds per scan, one colour
/// and line per series, each point labelled.
pub fn plot_runs(path: &Path, runs: &[RunPoint]) -> Result<()> {
    crate::atomic::with_temp_file(path, |tmp| draw_runs(tmp, path, runs))
}

/// [`plot_runs`] into `tmp`; errors name `path`.
fn draw_runs(tmp: &Path, path: &Path, runs: &[RunPoint]) -> Result<()> {
    let (s0, s1) = finite_bounds(runs.iter().map(|r| r.seconds_per_scan))
        .ok_or_else(|| Error::invalid("plot: no runs with a finite time per scan"))?;
    let (c0, c1) = finite_bounds(runs.iter().map(|r| r.cd))
        .ok_or_else(|| Error::invalid("plot: no runs with a finite CD"))?;
    let err = |e| plot_error(path, e);
    let root = BitMapBackend::new(tmp, (800, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Chamfer distance vs time per scan", ("sans-serif", 24))
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(70)
        // Extra room on the right for the labels of the slowest runs.
        .build_cartesian_2d(padded_range(s0.min(0.0), s1 * 1.12), padded_range(c0, c1))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("seconds per scan")
        .y_desc("CD (m)")
        .draw()
        .map_err(err)?;
    let mut names: Vec<&str> = Vec::new();
    for run in runs {
        if !names.contains(&run.series.as_str()) {
            names.push(&run.series);
        }
    }
    for (k, name) in names.iter().enumerate() {
        let colour = Palette99::pick(k).to_rgba();
        let mut points: Vec<&RunPoint> = runs.iter().filter(|r| r.series == *name).collect();
        points.sort_by(|a, b| a.seconds_per_scan.total_cmp(&b.seconds_per_scan));
        chart
            .draw_series(LineSeries::new(
                points.iter().map(|r| (r.seconds_per_scan, r.cd)),
                colour.stroke_width(2),
            ))
            .map_err(err)?
            .label(name.to_string())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
            });
        chart
            .draw_series(points.iter().map(|r| {
                EmptyElement::at((r.seconds_per_scan, r.cd))
                    + Circle::new((0, 0), 5, colour.filled())
                    + Text::new(r.label.clone(), (8, -16), ("sans-serif", 16).into_font())
            }))
            .map_err(err)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    /// Decodes an RGB(A) PNG into (width, height, pixels as RGB).
    fn decode(path: &Path) -> (u32, u32, Vec<[u8; 3]>) {
        let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
        let mut reader = decoder.read_info().unwrap();
        let mut buffer = vec![0; reader.output_buffer_size()];
        let frame = reader.next_frame(&mut buffer).unwrap();
        let channels = frame.color_type.samples();
        assert!(channels >= 3, "colour type {:?}", frame.color_type);
        let pixels = buffer[..frame.buffer_size()]
            .chunks(channels)
            .map(|c| [c[0], c[1], c[2]])
            .collect();
        (frame.width, frame.height, pixels)
    }

    fn scratch_path(name: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!("lidar-mcap-plot-{}-{name}.png", std::process::id()))
    }

    #[test]
    fn frame_plot_decodes_and_shows_data_and_text() {
        let path = scratch_path("frames");
        let t: Vec<f64> = (0..20).map(|i| i as f64 * 0.1).collect();
        let cd: Vec<f64> = t.iter().map(|x| 0.2 + 0.05 * x.sin()).collect();
        let distances: Vec<f64> = (0..5000).map(|i| (i % 300) as f64 * 0.005).collect();
        plot_scans(
            &path,
            &t,
            &cd,
            &DistanceHistogram::from_distances(&distances),
        )
        .unwrap();
        let (w, h, pixels) = decode(&path);
        assert_eq!((w, h), (1200, 500));
        let colours: HashSet<[u8; 3]> = pixels.iter().copied().collect();
        assert!(colours.len() > 10, "only {} colours", colours.len());
        let blue = pixels
            .iter()
            .filter(|p| p[2] > 200 && p[0] < 80 && p[1] < 80)
            .count();
        let red = pixels
            .iter()
            .filter(|p| p[0] > 200 && p[1] < 120 && p[2] < 120)
            .count();
        assert!(blue > 500 && red > 5000, "blue {blue}, red {red} pixels");
        // The caption band of the left panel holds dark, anti-aliased text pixels.
        let caption_dark = (0..40usize)
            .flat_map(|y| (0..600usize).map(move |x| y * 1200 + x))
            .filter(|&i| pixels[i].iter().all(|&c| c < 100))
            .count();
        assert!(
            caption_dark > 100,
            "caption looks empty ({caption_dark} dark pixels)"
        );
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn run_plot_decodes_and_rejects_empty_input() {
        let path = scratch_path("runs");
        let run = |series: &str, label: &str, s: f64, cd: f64| RunPoint {
            series: series.into(),
            label: label.into(),
            seconds_per_scan: s,
            cd,
        };
        let runs = vec![
            run("ScoreLiDAR", "8 steps", 5.37, 0.342),
            run("ScoreLiDAR", "4 steps", 3.23, 0.326),
            run("ScoreLiDAR", "1 step", 1.10, 0.548),
            run("LiDiff", "50 steps", 30.55, 0.375),
        ];
        plot_runs(&path, &runs).unwrap();
        let (w, h, pixels) = decode(&path);
        assert_eq!((w, h), (800, 600));
        let non_white = pixels.iter().filter(|p| **p != [255, 255, 255]).count();
        let colours: HashSet<[u8; 3]> = pixels.iter().copied().collect();
        assert!(
            non_white > 2000 && colours.len() > 10,
            "{non_white} non-white, {} colours",
            colours.len()
        );
        std::fs::remove_file(&path).ok();
        assert!(plot_runs(&path, &[]).is_err());
        assert!(plot_scans(&path, &[0.0], &[], &DistanceHistogram::default()).is_err());
    }

    #[test]
    fn distance_histogram_bins_and_merges() {
        let mut h =
            DistanceHistogram::from_distances(&[0.0, 0.019, 0.02, 1.99, 2.0, 5.0, f64::NAN]);
        assert_eq!(h.counts[0], 2);
        assert_eq!(h.counts[1], 1);
        assert_eq!(h.counts[99], 1);
        assert_eq!(h.beyond, 3);
        h.merge(&DistanceHistogram::from_distances(&[0.001]));
        assert_eq!(h.counts[0], 3);
        assert_eq!(h.total(), 8);
    }
}
