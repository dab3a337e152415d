//! A Velodyne HDL-64E as mounted on the KITTI car: 64 beams from +2° to -24.8°, a full turn of
//! `azimuth_steps` firings, 120 m range, centimetre range noise, intensity from the incidence angle
//! and the surface's albedo, and a small fraction of lost returns.
//!
//! The sweep is instantaneous (every ray leaves from the scan's pose), which makes the written
//! poses exact, as a test oracle needs. KITTI's odometry scans are not motion-compensated: a
//! randomised drive ([`super::domain`]) moves the sensor over the turn ([`Hdl64e::sweep_moving`])
//! and gives each laser its own bias, noise and dropout ([`BeamErrors`]).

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
    /// Per-laser errors of a randomised drive (`None`: every laser has the sigma and dropout
    /// above and no bias).
    pub beam_errors: Option<BeamErrors>,
    /// Unit ray directions in the sensor frame, beam-major.
    directions: Vec<[f32; 3]>,
}

/// How the sensor moves during one sweep (see [`Hdl64e::sweep_moving`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweepMotion {
    /// The sensor's displacement over the turn, in the scan pose's frame, metres.
    pub displacement: [f32; 3],
    /// Points in the scan pose's frame (motion-compensated) instead of the firing's.
    pub deskewed: bool,
}

/// Per-laser range bias, range noise and dropout (see [`super::domain::Domain`]).
#[derive(Debug, Clone, PartialEq)]
pub struct BeamErrors {
    pub bias: [f32; BEAMS],
    pub noise_sigma: [f32; BEAMS],
    pub dropout: [f32; BEAMS],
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
            beam_errors: None,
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
        self.sweep_moving(sets, world_from_lidar, seed, None)
    }

    /// [`Hdl64e::sweep`] with the sensor moving during the turn: firing `k` of each ring leaves
    /// from the scan pose plus `(k / steps − ½)` of the motion's displacement. Its point is given
    /// in the frame the sensor had then (the car's turn during the sweep is neglected), as an
    /// uncompensated real scan gives it: the world is smeared by up to half the displacement,
    /// with a seam straight ahead where the turn begins and ends. A deskewed motion gives it in
    /// the scan pose's frame instead, as a perfect motion compensation would.
    pub fn sweep_moving(
        &self,
        sets: &[&PartSet],
        world_from_lidar: &Pose,
        seed: u64,
        motion: Option<SweepMotion>,
    ) -> SensorScan {
        let displacement = motion.map(|m| m.displacement);
        let deskewed = motion.is_some_and(|m| m.deskewed);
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
        // A sensor-frame vector in the world frame.
        let to_world = |v: &[f32; 3]| {
            Vector::new(
                r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
                r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
                r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
            )
        };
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
                let (sigma, dropout, bias) = match &self.beam_errors {
                    None => (self.range_noise_sigma, self.dropout, None),
                    Some(e) => (e.noise_sigma[beam], e.dropout[beam], Some(e.bias[beam])),
                };
                let directions = &self.directions[beam * steps..(beam + 1) * steps];
                for (k, local) in directions.iter().enumerate() {
                    let dir = to_world(local);
                    // Draw every ray's random numbers whether or not it hits, so that one changed
                    // ray does not shift the noise of all the rays after it.
                    let lost: f32 = rng.random();
                    let range_error = rng.sample::<f32, _>(StandardNormal) * sigma;
                    let intensity_error = rng.sample::<f32, _>(StandardNormal) * 0.025;
                    let shift = displacement.map(|d| {
                        let f = k as f32 / steps as f32 - 0.5;
                        [d[0] * f, d[1] * f, d[2] * f]
                    });
                    let ray_origin = match shift {
                        None => origin,
                        Some(v) => origin + to_world(&v),
                    };
                    let ray = Ray::new(ray_origin, dir);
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
                    let loss = dropout + far * far * (1.0 - albedo * cos_incidence.sqrt());
                    if lost < loss {
                        continue;
                    }
                    let range = match bias {
                        None => hit.distance + range_error,
                        Some(b) => hit.distance + range_error + b,
                    };
                    if range < self.min_range || range > self.max_range {
                        continue;
                    }
                    // In the frame the sensor had when it fired, as a real driver reports it,
                    // or moved into the scan pose's frame when deskewed.
                    let at = [local[0] * range, local[1] * range, local[2] * range];
                    let at = match shift {
                        Some(v) if deskewed => [at[0] + v[0], at[1] + v[1], at[2] + v[2]],
                        _ => at,
                    };
                    let raw = albedo * (0.5 + 0.5 * cos_incidence) * (1.0 - 0.0015 * hit.distance)
                        + intensity_error;
                    // KITTI stores reflectance in steps of 0.01.
                    let intensity = (raw.clamp(0.0, 1.0) * 100.0).round() / 100.0;
                    ring.points.push([at[0], at[1], at[2], intensity]);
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
    fn a_moving_sweep_has_its_seam_straight_ahead_and_per_beam_errors_apply() {
        let mut sensor = Hdl64e::kitti(720).unwrap();
        // A wall 10 m ahead, facing the sensor.
        let wall = PartSet::new(vec![Part::new(
            Primitive::oriented_box(
                Vector::new(10.5, 0.0, 0.0),
                Vector::new(0.5, 30.0, 30.0),
                0.0,
            ),
            Surface::new(50, 0, 0.6),
        )]);
        let pose = Pose::identity();
        let ahead = |scan: &SensorScan, left: bool| -> f32 {
            let xs: Vec<f32> = scan
                .points
                .iter()
                .filter(|p| p[0] > 5.0 && p[2].abs() < 1.0 && p[1].abs() < 0.4)
                // Strictly off the first firing (y = 0), which starts the turn.
                .filter(|p| if left { p[1] > 1e-3 } else { p[1] < -1e-3 })
                .map(|p| p[0])
                .collect();
            assert!(!xs.is_empty());
            xs.iter().sum::<f32>() / xs.len() as f32
        };
        let still = sensor.sweep(&[&wall], &pose, 3);
        assert_eq!(still, sensor.sweep_moving(&[&wall], &pose, 3, None));
        assert!((ahead(&still, true) - 10.0).abs() < 0.05);
        assert!((ahead(&still, false) - 10.0).abs() < 0.05);
        // Moving 1 m forward over the turn: the first firings (just left of ahead) leave 0.5 m
        // behind the scan pose, the last ones (just right of it) 0.5 m in front.
        let motion = SweepMotion {
            displacement: [1.0, 0.0, 0.0],
            deskewed: false,
        };
        let moving = sensor.sweep_moving(&[&wall], &pose, 3, Some(motion));
        assert!((ahead(&moving, true) - 10.5).abs() < 0.05);
        assert!((ahead(&moving, false) - 9.5).abs() < 0.05);
        // Deskewed, the points are back in the scan pose's frame: the wall at 10 m again.
        let deskewed = SweepMotion {
            deskewed: true,
            ..motion
        };
        let deskewed = sensor.sweep_moving(&[&wall], &pose, 3, Some(deskewed));
        assert!((ahead(&deskewed, true) - 10.0).abs() < 0.05);
        assert!((ahead(&deskewed, false) - 10.0).abs() < 0.05);
        // A per-beam bias moves every return of its laser alone.
        let mut errors = BeamErrors {
            bias: [0.0; BEAMS],
            noise_sigma: [sensor.range_noise_sigma; BEAMS],
            dropout: [0.0; BEAMS],
        };
        errors.bias[6] = 0.3;
        sensor.beam_errors = Some(errors);
        let biased = sensor.sweep(&[&wall], &pose, 3);
        let elevation = sensor.elevations[6] as f32;
        let on_beam = |p: &&[f32; 4]| {
            let e = (p[2] / (p[0] * p[0] + p[1] * p[1]).sqrt()).atan();
            (e - elevation).abs() < 0.001 && p[1].abs() < 0.4 && p[0] > 5.0
        };
        let x: Vec<f32> = biased.points.iter().filter(on_beam).map(|p| p[0]).collect();
        assert!(!x.is_empty());
        assert!(x.iter().all(|&x| (x - 10.3).abs() < 0.06), "{x:?}");
        assert!(biased.points.len() >= still.points.len(), "no dropout");
    }

    #[test]
    fn rejects_zero_azimuth_steps() {
        assert!(Hdl64e::kitti(0).is_err());
    }
}
