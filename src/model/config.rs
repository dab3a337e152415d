//! Model presets. One struct holds every size and diffusion constant so that a checkpoint's JSON
//! sidecar fully describes the network that its weights belong to.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Upper bounds of a configuration (the `lidiff` preset has 4 stages, width 256, 2 blocks,
/// 180,000 points and 1,000 steps).
pub const MAX_STAGES: usize = 8;
pub const MAX_WIDTH: usize = 1024;
pub const MAX_BLOCKS: usize = 8;
pub const MAX_POINTS: usize = 4_000_000;
pub const MAX_DIFFUSION_STEPS: usize = 100_000;

/// The named network sizes, shared by the diffusion model and the refiner: `tiny` (unit
/// tests), `lite` (the CPU default) and `lidiff` (the paper's scale).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    Tiny,
    #[default]
    Lite,
    Lidiff,
}

impl Preset {
    pub const ALL: [Preset; 3] = [Preset::Tiny, Preset::Lite, Preset::Lidiff];

    /// The name in sidecars, metadata and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Tiny => "tiny",
            Preset::Lite => "lite",
            Preset::Lidiff => "lidiff",
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                Error::invalid(format!(
                    "unknown preset {s:?} (expected tiny, lite or lidiff)"
                ))
            })
    }
}

/// Sizes of the network, the input preprocessing and the diffusion process.
///
/// `channels` lists the stem width, then one width per down stage, then one per up stage, so it
/// has `2 * stages + 1` entries (LiDiff: `[32, 32, 64, 128, 256, 256, 128, 96, 96]`, four stages).
/// The condition encoder reuses the stem and down-stage widths.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// The preset this configuration started from.
    pub preset: Preset,
    /// Edge of the finest voxels, metres.
    pub voxel_size: f32,
    /// Points of the scan's farthest-point sample the scene starts from (and, without
    /// `condition_points`, the condition too).
    pub scan_points: usize,
    /// Points of the completed scene (the scan repeated `scene_points / scan_points` times).
    pub scene_points: usize,
    /// Points of the scan the condition encoder sees, when more than `scan_points`: the
    /// condition is then a denser farthest-point sample, and the scene still starts from
    /// `scan_points` (`preprocess::condition_sample`). LiDiff conditions on the whole scan;
    /// `None` (every sidecar before this field) conditions on the `scan_points` sample.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub condition_points: Option<usize>,
    /// Stem, down-stage and up-stage widths (`2 * stages + 1` entries).
    pub channels: Vec<usize>,
    /// Residual blocks after each down or up convolution (LiDiff: 2).
    pub residual_blocks: usize,
    /// Width of the sinusoidal timestep embedding.
    pub timestep_embedding: usize,
    /// Hidden width of the per-point head (LiDiff: 20).
    pub head_hidden: usize,
    /// Input scan points closer than this are the ego vehicle and are dropped, metres.
    pub min_range: f32,
    /// Input and ground-truth points farther than this are dropped, metres.
    pub max_range: f32,
    /// Points below this height (sensor frame) are dropped, metres.
    pub min_z: f32,
    /// Number of diffusion timesteps (LiDiff: 1000).
    pub diffusion_steps: usize,
    /// First beta of the linear schedule.
    pub beta_start: f64,
    /// Last beta of the linear schedule.
    pub beta_end: f64,
    /// Probability of training a step without the condition (classifier-free guidance).
    pub condition_dropout: f64,
    /// Weight of the `(mean ε̂)² + (std ε̂ − 1)²` regulariser (LiDiff: 5).
    pub regularization_weight: f64,
}

impl ModelConfig {
    /// The configuration of a preset (each is checked by [`Self::validate`] in the tests).
    pub fn preset(preset: Preset) -> Self {
        let base = ModelConfig {
            preset,
            voxel_size: 0.1,
            scan_points: 2_500,
            scene_points: 25_000,
            condition_points: None,
            channels: vec![16, 24, 32, 48, 32, 24, 16],
            residual_blocks: 1,
            timestep_embedding: 32,
            head_hidden: 20,
            min_range: 3.5,
            max_range: 50.0,
            min_z: -4.0,
            diffusion_steps: 1000,
            beta_start: 3.5e-5,
            beta_end: 0.007,
            condition_dropout: 0.1,
            regularization_weight: 5.0,
        };
        match preset {
            Preset::Tiny => ModelConfig {
                voxel_size: 0.2,
                scan_points: 256,
                scene_points: 2_048,
                channels: vec![8, 12, 16, 12, 12],
                timestep_embedding: 16,
                head_hidden: 16,
                ..base
            },
            Preset::Lite => base,
            Preset::Lidiff => ModelConfig {
                voxel_size: 0.05,
                scan_points: 18_000,
                scene_points: 180_000,
                channels: vec![32, 32, 64, 128, 256, 256, 128, 96, 96],
                residual_blocks: 2,
                timestep_embedding: 96,
                ..base
            },
        }
    }

    /// Number of down (and up) stages.
    pub fn stages(&self) -> usize {
        self.channels.len() / 2
    }

    /// Points of the scan the condition encoder sees.
    pub fn condition_count(&self) -> usize {
        self.condition_points.unwrap_or(self.scan_points)
    }

    /// Width of the condition encoder's output (the deepest down stage).
    pub fn condition_channels(&self) -> usize {
        self.channels[self.stages()]
    }

    /// Checks the invariants the network relies on, so that a hand-edited sidecar fails early.
    pub fn validate(&self) -> Result<()> {
        let fail = |message: String| Err(Error::invalid(format!("model config: {message}")));
        if self.channels.len() < 3 || self.channels.len().is_multiple_of(2) {
            return fail(format!(
                "channels needs 2 * stages + 1 >= 3 entries, got {}",
                self.channels.len()
            ));
        }
        if self.channels.contains(&0) {
            return fail("channels must be positive".into());
        }
        // Bounds far above the paper's sizes: a sidecar (user input) must not make the loader
        // allocate terabytes before the weights are even compared.
        if self.channels.len() > 2 * MAX_STAGES + 1
            || self.channels.iter().any(|&c| c > MAX_WIDTH)
            || self.head_hidden > MAX_WIDTH
            || self.timestep_embedding > MAX_WIDTH
            || self.residual_blocks > MAX_BLOCKS
            || self.scene_points > MAX_POINTS
            || self.diffusion_steps > MAX_DIFFUSION_STEPS
        {
            return fail(format!(
                "sizes beyond any model this tool runs (at most {MAX_STAGES} stages, width {MAX_WIDTH}, {MAX_BLOCKS} residual blocks, {MAX_POINTS} scene points, {MAX_DIFFUSION_STEPS} diffusion steps)"
            ));
        }
        if !(self.voxel_size.is_finite() && self.voxel_size > 0.0) {
            return fail(format!(
                "voxel_size must be positive, got {}",
                self.voxel_size
            ));
        }
        if self.scan_points == 0 || self.scene_points < self.scan_points {
            return fail(format!(
                "need 0 < scan_points <= scene_points, got {} and {}",
                self.scan_points, self.scene_points
            ));
        }
        if let Some(c) = self.condition_points
            && !(self.scan_points < c && c <= MAX_POINTS)
        {
            return fail(format!(
                "need scan_points < condition_points <= {MAX_POINTS}, got {} and {c}",
                self.scan_points
            ));
        }
        if self.timestep_embedding < 2 || !self.timestep_embedding.is_multiple_of(2) {
            return fail(format!(
                "timestep_embedding must be even and >= 2, got {}",
                self.timestep_embedding
            ));
        }
        if self.head_hidden == 0 {
            return fail("head_hidden must be positive".into());
        }
        if self.diffusion_steps < 2 {
            return fail("diffusion_steps must be >= 2".into());
        }
        if !(0.0 < self.beta_start && self.beta_start <= self.beta_end && self.beta_end < 1.0) {
            return fail(format!(
                "need 0 < beta_start <= beta_end < 1, got {} and {}",
                self.beta_start, self.beta_end
            ));
        }
        if !(0.0..=1.0).contains(&self.condition_dropout) {
            return fail(format!(
                "condition_dropout must be in [0, 1], got {}",
                self.condition_dropout
            ));
        }
        if !(self.min_range >= 0.0 && self.min_range < self.max_range) {
            return fail(format!(
                "need 0 <= min_range < max_range, got {} and {}",
                self.min_range, self.max_range
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_lidiff_matches_the_paper() {
        for name in ["tiny", "lite", "lidiff"] {
            let preset: Preset = name.parse().unwrap();
            assert_eq!(preset.name(), name);
            let config = ModelConfig::preset(preset);
            config.validate().unwrap();
            assert_eq!(config.preset, preset);
        }
        let json = serde_json::to_string(&ModelConfig::preset(Preset::Lite)).unwrap();
        assert!(
            json.contains(r#""preset":"lite""#),
            "sidecars keep the name: {json}"
        );
        let lidiff = ModelConfig::preset(Preset::Lidiff);
        assert_eq!(
            lidiff.channels,
            vec![32, 32, 64, 128, 256, 256, 128, 96, 96]
        );
        assert_eq!(lidiff.stages(), 4);
        assert_eq!(lidiff.condition_channels(), 256);
        assert_eq!((lidiff.scan_points, lidiff.scene_points), (18_000, 180_000));
        assert!(
            !json.contains("condition_points"),
            "sidecars without a denser condition are written as before: {json}"
        );
        let mut denser = ModelConfig::preset(Preset::Lite);
        denser.condition_points = Some(25_000);
        denser.validate().unwrap();
        assert_eq!(denser.condition_count(), 25_000);
        for not_denser in [100, 2_500] {
            denser.condition_points = Some(not_denser);
            let e = denser.validate().unwrap_err().to_string();
            assert!(e.contains("condition_points"), "{not_denser}: {e}");
        }
        let e = "huge".parse::<Preset>().unwrap_err().to_string();
        assert!(e.contains("huge") && e.contains("lidiff"), "{e}");
    }

    #[test]
    fn validate_rejects_an_even_channel_list() {
        let mut config = ModelConfig::preset(Preset::Tiny);
        config.channels = vec![8, 8, 8, 8];
        assert!(config.validate().is_err());
    }
}
