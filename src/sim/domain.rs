//! Domain randomisation (`simulate --randomize`): each drive draws its own nuisance parameters of
//! the world and the sensor, so that a model trained on many drives sees rough ground, clutter,
//! shrubs, per-laser calibration errors and a sweep smeared by the car's motion, instead of
//! learning one clean street and one perfect sensor. Real KITTI scans have all of these.
//!
//! Off by default: the plain simulator stays what the fixtures, the oracles and the shipped
//! models' training data were made with.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::scene::stream_seed;
use super::sensor::{BEAMS, BeamErrors};

/// The nuisance parameters of one randomised drive.
#[derive(Debug, Clone, PartialEq)]
pub struct Domain {
    /// Multiplier on the terrain's short bumps beyond the sidewalks (1: the plain simulator).
    pub terrain_roughness: f64,
    /// Clutter objects (bins, boxes, bollards, bicycles, low walls) per 100 m of each side.
    pub clutter_per_100m: f64,
    /// Shrub clumps (several overlapping balls) per 100 m of each side, on the terrain.
    pub shrubs_per_100m: f64,
    /// Per-laser range bias (a calibration error: each ring sits a little off), range noise
    /// and dropout (weak or badly aligned lasers).
    pub beam_errors: BeamErrors,
    /// Whether each firing leaves from where the car was at its time in the 0.1 s sweep (as in
    /// KITTI's raw scans) instead of from the scan's pose.
    pub motion_distortion: bool,
    /// With motion distortion, report each point in the scan pose's frame (a deskewed scan)
    /// instead of the frame the sensor had when it fired. Not drawn: `simulate --deskew`.
    pub deskewed: bool,
}

impl Domain {
    /// The domain of the drive with `seed` (its own random stream, so the plain parts of the
    /// scene are those of the same seed without randomisation).
    pub fn draw(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(seed, 500));
        let bias_sigma: f32 = rng.random_range(0.0..0.03);
        let noise_lo: f32 = rng.random_range(0.008..0.015);
        let noise_hi: f32 = noise_lo * rng.random_range(1.0..3.0);
        let dropout_hi: f32 = rng.random_range(0.02..0.15);
        let mut beam_errors = BeamErrors {
            bias: [0.0; BEAMS],
            noise_sigma: [0.0; BEAMS],
            dropout: [0.0; BEAMS],
        };
        for beam in 0..BEAMS {
            beam_errors.bias[beam] = rng.sample::<f32, _>(StandardNormal) * bias_sigma;
            beam_errors.noise_sigma[beam] = rng.random_range(noise_lo..=noise_hi);
            beam_errors.dropout[beam] = rng.random_range(0.01..=dropout_hi);
        }
        Self {
            terrain_roughness: rng.random_range(1.0..4.0),
            clutter_per_100m: rng.random_range(2.0..20.0),
            shrubs_per_100m: rng.random_range(2.0..25.0),
            beam_errors,
            motion_distortion: rng.random_bool(0.75),
            deskewed: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_are_seeded_and_in_range() {
        let a = Domain::draw(3);
        assert_eq!(a, Domain::draw(3));
        assert_ne!(a, Domain::draw(4));
        assert!((1.0..4.0).contains(&a.terrain_roughness));
        assert!(
            a.beam_errors
                .noise_sigma
                .iter()
                .all(|&s| (0.008..=0.045).contains(&s))
        );
        assert!(
            a.beam_errors
                .dropout
                .iter()
                .all(|&p| (0.01..=0.15).contains(&p))
        );
        assert!(a.beam_errors.bias.iter().all(|b| b.abs() < 0.2));
    }
}
