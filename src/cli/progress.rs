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

/// Moves a training bar to `step` of `total` with `message`; where the bar is hidden (nohup,
/// CI), prints the message every `every` steps and at the end instead.
pub fn report(pb: &ProgressBar, step: usize, total: usize, every: usize, message: &str) {
    pb.set_position(step as u64);
    if pb.is_hidden() && (step.is_multiple_of(every.max(1)) || step == total) {
        eprintln!("step {step}/{total}: {message}");
    }
    pb.set_message(message.to_string());
}

/// A training bar that shows each step's loss with its running average (weight 0.02).
pub struct TrainingBar {
    pb: ProgressBar,
    total: usize,
    every: usize,
    smoothed: Option<f64>,
}

impl TrainingBar {
    /// `what` names the command; hidden bars print every `every` steps.
    pub fn new(total: usize, what: &str, every: usize) -> Self {
        Self {
            pb: bar(total, what, "steps"),
            total,
            every,
            smoothed: None,
        }
    }

    /// Says what is about to be trained ("training preset lite on 360 pairs from 9 files for
    /// 4000 steps") and opens the bar.
    pub fn announce(
        what: &str,
        run: &str,
        examples: &str,
        files: usize,
        steps: usize,
        every: usize,
    ) -> Self {
        eprintln!("training {run} on {examples} from {files} files for {steps} steps");
        Self::new(steps, what, every)
    }

    /// Step `step` with `name` = `loss`, and `detail` after it.
    pub fn update(&mut self, step: usize, name: &str, loss: f64, detail: &str) {
        let s = self.smoothed.map_or(loss, |s| 0.98 * s + 0.02 * loss);
        self.smoothed = Some(s);
        report(
            &self.pb,
            step,
            self.total,
            self.every,
            &format!("{name} {loss:.4} (avg {s:.4}) {detail}"),
        );
    }

    pub fn finish(&self) {
        self.pb.finish_and_clear();
    }
}
