//! A Velodyne HDL-64E as mounted on the KITTI car: 64 beams from +2° to -24.8°, a full turn of
//! `azimuth_steps` firings, 120 m range, centimetre range noise, intensity from the incidence angle
//! and the surface's albedo, and a small fraction of lost returns.
//!
//! The sweep is instantaneous (every ray leaves from the scan's pose). KITTI's odometry scans are
//! not motion-compensated either, but an instantaneous sweep makes the written poses exact, which
//! is what a test oracle needs.

use nalgebra::{Matrix3, Vector3};
use parry3d::math::Vector;
use parry3d::query::Ray;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;

use super::scene::stream_seed;
use super::world::{PartSet, cast_scene};
use crate::error::{Error, Result};
use crate::geometry::Pose;

/// Number of lasers.
pub const BEAMS: usize = 64;
/// Firings per laser per turn at 10 Hz (0.1728° azimuth resolution).
pub const DEFAULT_AZIMUTH_STEPS: usize = 2083;

/// The sensor model's parameters.
#[derive(Debug, Clone)]
pub struct Hdl64e {
    /// Elevation of each laser, radians, top laser first (the order rings appear in a KITTI scan).
    pub elevations: [f64; BEAMS],
    pub azimuth_steps: usize,
    pub max_range: f32,
    /// Returns closer than this are discarded (the sensor's blind zone).
    pub min_range: f32,
    /// Standard deviation of the range error, metres.
    pub range_noise_sigma: f32,
    /// Probability that a return is lost regardless of range.
    pub dropout: f32,
    /// Unit ray directions in the sensor frame, beam-major.
    directions: Vec<[f32; 3]>,
}

/// One simulated scan: KITTI's `x, y, z, intensity` quadruples in the sensor frame and the
/// `.label` value of each point.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SensorScan {
    pub points: Vec<[f32; 4]>,
    pub labels: Vec<u32>,
}

impl SensorScan {
    /// The parts (rings, chunks) one after the other, in order.
    pub fn concatenate(parts: Vec<SensorScan>) -> SensorScan {
        let total = parts.iter().map(|part| part.points.len()).sum();
        let mut scan = SensorScan {
            points: Vec::with_capacity(total),
            labels: Vec::with_capacity(total),
        };
        for part in parts {
            scan.points.extend_from_slice(&part.points);
            scan.labels.extend_from_slice(&part.labels);
        }
        scan
    }
}

impl Hdl64e {
    /// The KITTI HDL-64E: the upper block's 32 lasers from +2.0° to -8.33° (1/3° apart), the lower
    /// block's 32 from -8.83° to -24.8° (about 1/2° apart).
    pub fn kitti(azimuth_steps: usize) -> Result<Self> {
        if azimuth_steps == 0 || azimuth_steps > 100_000 {
            return Err(Error::invalid(format!(
                "azimuth steps must be in 1..=100000, got {azimuth_steps}"
            )));
        }
        let mut elevations = [0.0; BEAMS];
        for (i, elevation) in elevations.iter_mut().enumerate() {
            let degrees = if i < 32 {
                2.0 - (2.0 + 8.33) * i as f64 / 31.0
            } else {
                -8.83 - (24.8 - 8.83) * (i - 32) as f64 / 31.0
            };
            *elevation = degrees.to_radians();
        }
        let mut directions = Vec::with_capacity(BEAMS * azimuth_steps);
        for elevation in elevations {
            let (sin_e, cos_e) = elevation.sin_cos();
            for k in 0..azimuth_steps {
                // Each ring starts straight ahead and turns counter-clockwise, as in KITTI's files.
                let azimuth = std::f64::consts::TAU * k as f64 / azimuth_steps as f64;
                let (sin_a, cos_a) = azimuth.sin_cos();
                directions.push([(cos_e * cos_a) as f32, (cos_e * sin_a) as f32, sin_e as f32]);
            }
        }
        Ok(Self {
            elevations,
            azimuth_steps,
            max_range: 120.0,
            min_range: 2.5,
            range_noise_sigma: 0.012,
            dropout: 0.02,
            directions,
        })
    }

    /// Rays per sweep.
    pub fn rays(&self) -> usize {
        self.directions.len()
    }

    /// Casts one sweep from `world_from_lidar` against the given hierarchies (ground, static
    /// objects, moving parts: see `world::cast_scene`). The random
    /// draws of each beam come from their own stream seeded by `(seed, beam)`, so the result does
    /// not depend on how rayon splits the beams over threads.
    pub fn sweep(&self, sets: &[&PartSet], world_from_lidar: &Pose, seed: u64) -> SensorScan {
        let rotation: Matrix3<f64> = world_from_lidar.rotation_matrix();
        let r: [[f32; 3]; 3] = [
            [
                rotation[(0, 0)] as f32,
                rotation[(0, 1)] as f32,
                rotation[(0, 2)] as f32,
            ],
            [
                rotation[(1, 0)] as f32,
                rotation[(1, 1)] as f32,
                rotation[(1, 2)] as f32,
            ],
            [
                rotation[(2, 0)] as f32,
                rotation[(2, 1)] as f32,
                rotation[(2, 2)] as f32,
            ],
        ];
        let t: Vector3<f64> = world_from_lidar.translation();
        let origin = Vector::new(t.x as f32, t.y as f32, t.z as f32);
        let steps = self.azimuth_steps;
        let rings: Vec<SensorScan> = (0..BEAMS)
            .into_par_iter()
            .map(|beam| {
                let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(seed, beam as u64));
                let mut ring = SensorScan {
                    points: Vec::with_capacity(steps),
                    labels: Vec::with_capacity(steps),
                };
                let mut hint = None;
                for local in &self.directions[beam * steps..(beam + 1) * steps] {
                    let dir = Vector::new(
                        r[0][0] * local[0] + r[0][1] * local[1] + r[0][2] * local[2],
                        r[1][0] * local[0] + r[1][1] * local[1] + r[1][2] * local[2],
                        r[2][0] * local[0] + r[2][1] * local[1] + r[2][2] * local[2],
                    );
                    // Draw every ray's random numbers whether or not it hits, so that one changed
                    // ray does not shift the noise of all the rays after it.
                    let lost: f32 = rng.random();
                    let range_error = rng.sample::<f32, _>(StandardNormal) * self.range_noise_sigma;
                    let intensity_error = rng.sample::<f32, _>(StandardNormal) * 0.025;
                    let ray = Ray::new(origin, dir);
                    let Some((key, hit)) = cast_scene(sets, &ray, self.max_range, hint) else {
                        continue;
                    };
                    hint = Some(key);
                    let cos_incidence = -hit.normal.dot(dir);
                    if cos_incidence < 0.02 {
                        continue;
                    }
                    let albedo = hit.surface.albedo;
                    // Weak returns fade out towards the end of the range: dark, far, grazing surfaces
                    // are lost first.
                    let far = ((hit.distance - 50.0) / 70.0).clamp(0.0, 1.0);
                    let loss = self.dropout + far * far * (1.0 - albedo * cos_incidence.sqrt());
                    if lost < loss {
                        continue;
                    }
                    let range = hit.distance + range_error;
                    if range < self.min_range || range > self.max_range {
                        continue;
                    }
                    let raw = albedo * (0.5 + 0.5 * cos_incidence) * (1.0 - 0.0015 * hit.distance)
                        + intensity_error;
                    // KITTI stores reflectance in steps of 0.01.
                    let intensity = (raw.clamp(0.0, 1.0) * 100.0).round() / 100.0;
                    ring.points.push([
                        local[0] * range,
                        local[1] * range,
                        local[2] * range,
                        intensity,
                    ]);
                    ring.labels.push(hit.surface.label_value());
                }
                ring
            })
            .collect();
        SensorScan::concatenate(rings)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::world::{Part, Primitive, Surface};
    use parry3d::shape::Triangle;

    #[test]
    fn flat_ground_gives_rings_at_the_beam_elevations() {
        let sensor = Hdl64e::kitti(360).unwrap();
        let ground = PartSet::new(vec![
            Part::new(
                Primitive::Triangle(Triangle::new(
                    Vector::new(-200.0, -200.0, 0.0),
                    Vector::new(200.0, -200.0, 0.0),
                    Vector::new(200.0, 200.0, 0.0),
                )),
                Surface::new(40, 0, 0.3),
            ),
            Part::new(
                Primitive::Triangle(Triangle::new(
                    Vector::new(-200.0, -200.0, 0.0),
                    Vector::new(200.0, 200.0, 0.0),
                    Vector::new(-200.0, 200.0, 0.0),
                )),
                Surface::new(40, 0, 0.3),
            ),
        ]);
        let mut pose = Pose::identity();
        pose.matrix[(2, 3)] = 1.73;
        let scan = sensor.sweep(&[&ground], &pose, 1);
        assert_eq!(scan.points.len(), scan.labels.len());
        // Only downward beams reach the ground within 120 m: about 56 of 64, minus dropouts.
        assert!(
            scan.points.len() > 50 * 360 && scan.points.len() < 58 * 360,
            "{}",
            scan.points.len()
        );
        for p in &scan.points {
            assert!((p[2] + 1.73).abs() < 0.1, "z {}", p[2]);
            assert!((0.0..=1.0).contains(&p[3]));
        }
        assert!(scan.labels.iter().all(|&l| l == 40));
        let again = sensor.sweep(&[&ground], &pose, 1);
        assert_eq!(scan, again);
        let other = sensor.sweep(&[&ground], &pose, 2);
        assert_ne!(scan, other);
    }

    #[test]
    fn rejects_zero_azimuth_steps() {
        assert!(Hdl64e::kitti(0).is_err());
    }
}
