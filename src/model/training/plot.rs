//! Loss plots of the training logs: drawn at every checkpoint by [`super::RunLog`], and from a
//! log file by `lidar-mcap plot-log`.

use std::path::Path;

use crate::error::{Error, Result};

use super::{LossRow, read_rows};

/// Redraws the plot of a loss log written by any training command (`X.loss.csv` of `train` or
/// `train-refiner`, `X.distill.csv` of `distill`), recognised by its header; returns the rows.
/// For a run stopped between checkpoints, or a log trimmed by hand.
pub fn plot_log(csv: &Path, png: &Path) -> Result<usize> {
    fn rows<R: LossRow>(text: &str, csv: &Path, png: &Path) -> Result<usize> {
        let rows = read_rows::<R>(text, csv)?;
        plot_losses(&rows, png)?;
        Ok(rows.len())
    }
    let text = crate::input::read_text(csv, "loss log")?;
    match text.lines().next().unwrap_or_default() {
        super::teacher::TeacherLoss::HEADER => rows::<super::teacher::TeacherLoss>(&text, csv, png),
        super::distill::DistillLosses::HEADER
        | super::distill::DistillLosses::HEADER_V1
        | super::distill::DistillLosses::HEADER_V2 => {
            rows::<super::distill::DistillLosses>(&text, csv, png)
        }
        super::refiner::RefinerLoss::HEADER => rows::<super::refiner::RefinerLoss>(&text, csv, png),
        other => Err(Error::parse(
            csv,
            1,
            format!("{other:?} is not the header of a lidar-mcap loss log"),
        )),
    }
}

/// A plotted line: legend name (empty: none), colour, stroke width, (step, value) points.
type Series = (String, plotters::style::RGBColor, u32, Vec<(usize, f64)>);

/// Draws every series of the rows per step on a log scale as a PNG, with its moving average.
pub fn plot_losses<R: LossRow>(history: &[R], path: &Path) -> Result<()> {
    use plotters::prelude::*;
    if history.is_empty() {
        return Ok(());
    }
    const COLORS: [RGBColor; 6] = [
        RGBColor(90, 90, 90),
        RGBColor(200, 60, 60),
        RGBColor(40, 120, 200),
        RGBColor(40, 160, 80),
        RGBColor(0, 0, 0),
        RGBColor(200, 140, 0),
    ];
    // Every series twice: each step's value, faded, and its moving average over 50 steps in
    // full colour (one scan per step makes the raw values noisy).
    let names: Vec<&'static str> = history[0].series().iter().map(|s| s.0).collect();
    let window = 50usize;
    let mut raw_lines = Vec::new();
    let mut mean_lines = Vec::new();
    for (i, &name) in names.iter().enumerate() {
        let points: Vec<(usize, f64)> = history
            .iter()
            .filter_map(|r| r.series().get(i).and_then(|s| s.1).map(|v| (r.step(), v)))
            .filter(|(_, v)| v.is_finite() && *v > 0.0)
            .collect();
        let smooth = (0..points.len())
            .map(|j| {
                let slice = &points[j.saturating_sub(window - 1)..=j];
                (
                    points[j].0,
                    slice.iter().map(|v| v.1).sum::<f64>() / slice.len() as f64,
                )
            })
            .collect();
        let color = COLORS[i % COLORS.len()];
        let fade = |c: u8| ((c as u16 + 2 * 255) / 3) as u8;
        let faded = RGBColor(fade(color.0), fade(color.1), fade(color.2));
        raw_lines.push((String::new(), faded, 1, points));
        mean_lines.push((format!("{name} (mean of {window})"), color, 2, smooth));
    }
    let all: Vec<Series> = raw_lines.into_iter().chain(mean_lines).collect();
    let values = all.iter().flat_map(|s| s.3.iter().map(|p| p.1));
    let min = values.clone().fold(f64::INFINITY, f64::min).max(1e-12);
    let max = values.fold(0.0, f64::max).max(min * 1.01);
    let first = history.first().map_or(0, |r| r.step().saturating_sub(1));
    let last = history.last().map_or(1, |r| r.step()).max(first + 1);
    let draw =
        |file: &Path, with_text: bool| -> std::result::Result<(), Box<dyn std::error::Error>> {
            let root = BitMapBackend::new(file, (900, 500)).into_drawing_area();
            root.fill(&WHITE)?;
            let mut builder = ChartBuilder::on(&root);
            builder.margin(20);
            if with_text {
                builder
                    .caption(R::TITLE, ("sans-serif", 22))
                    .x_label_area_size(40)
                    .y_label_area_size(60);
            }
            let mut chart = builder.build_cartesian_2d(first..last, (min..max).log_scale())?;
            // Without a font there is no mesh at all: plotters 0.3.7 loops forever computing the
            // key points of an axis asked for zero labels.
            if with_text {
                chart
                    .configure_mesh()
                    .x_desc("step")
                    .y_desc("loss")
                    .y_label_formatter(&|v| format!("{v:.3}"))
                    .draw()?;
            }
            for (name, color, width, points) in &all {
                let style = color.stroke_width(*width);
                let drawn = chart.draw_series(LineSeries::new(points.iter().copied(), style))?;
                if with_text && !name.is_empty() {
                    let color = *color;
                    drawn
                        .label(name.as_str())
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
                }
            }
            if with_text {
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::UpperRight)
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .draw()?;
            }
            root.present()?;
            Ok(())
        };
    // Drawn to a temporary file and renamed, like every other output. Text needs a system
    // font; without one, still draw the curves.
    crate::atomic::with_temp_file(path, |tmp| {
        draw(tmp, true)
            .or_else(|_| draw(tmp, false))
            .map_err(|e| Error::Model(format!("{}: drawing the loss plot: {e}", path.display())))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plot_log_redraws_any_commands_log_and_refuses_other_csv() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("r.loss.csv");
        let mut text = format!("{}\n", super::super::refiner::RefinerLoss::HEADER);
        for step in 1..=120 {
            let cd = 0.3 / (1.0 + step as f64 / 40.0);
            text.push_str(&format!("{step},{cd},{},{},1e-3,0.9\n", cd * 0.7, cd * 1.3));
        }
        std::fs::write(&csv, text).unwrap();
        let png = dir.path().join("r.png");
        assert_eq!(plot_log(&csv, &png).unwrap(), 120);
        assert!(std::fs::metadata(&png).unwrap().len() > 1000);
        std::fs::write(&csv, "a,b\n1,2\n").unwrap();
        let err = plot_log(&csv, &png).unwrap_err().to_string();
        assert!(
            err.contains("not the header of a lidar-mcap loss log"),
            "{err}"
        );
    }
}
