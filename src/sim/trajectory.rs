//! The ego vehicle's drive along the street: scan timestamps and LiDAR poses.
//!
//! The speed and the position in the lane vary smoothly (closed-form sinusoids, so that any
//! timestamp can be evaluated without integrating), the body follows the ground's slope and camber,
//! and a small suspension sway adds the pitch and roll wobble real poses have.

use nalgebra::{Matrix3, Matrix4, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::street::{LANE_OFFSET, Street};
use crate::geometry::Pose;

/// Height of the LiDAR's optical centre above the road, metres (KITTI's HDL-64E mounting).
pub const MOUNTING_HEIGHT: f64 = 1.73;

/// The closed-form motion of the ego vehicle in street coordinates.
#[derive(Debug, Clone, Copy)]
pub struct EgoMotion {
    /// Mean speed, m/s.
    mean_speed: f64,
    speed_amplitude: f64,
    speed_period_secs: f64,
    speed_phase: f64,
    sway_amplitude: f64,
    sway_period_secs: f64,
    sway_phase: f64,
    pitch_amplitude: f64,
    roll_amplitude: f64,
}

impl EgoMotion {
    /// A drive at 7.5-10 m/s (27-36 km/h, urban KITTI speeds) with ±1 m/s speed changes.
    pub fn random(rng: &mut ChaCha8Rng) -> Self {
        Self {
            mean_speed: rng.random_range(7.5..10.0),
            speed_amplitude: rng.random_range(0.5..1.2),
            speed_period_secs: rng.random_range(12.0..25.0),
            speed_phase: rng.random_range(0.0..std::f64::consts::TAU),
            sway_amplitude: rng.random_range(0.05..0.2),
            sway_period_secs: rng.random_range(6.0..12.0),
            sway_phase: rng.random_range(0.0..std::f64::consts::TAU),
            pitch_amplitude: rng.random_range(0.001..0.004),
            roll_amplitude: rng.random_range(0.0005..0.002),
        }
    }

    /// Arc length travelled at `time_secs` (0 at time 0).
    pub fn s_at(&self, time_secs: f64) -> f64 {
        let w = std::f64::consts::TAU / self.speed_period_secs;
        self.mean_speed * time_secs
            - self.speed_amplitude / w
                * ((w * time_secs + self.speed_phase).cos() - self.speed_phase.cos())
    }

    /// Speed along the street at `time_secs`, m/s.
    pub fn speed_at(&self, time_secs: f64) -> f64 {
        let w = std::f64::consts::TAU / self.speed_period_secs;
        self.mean_speed + self.speed_amplitude * (w * time_secs + self.speed_phase).sin()
    }

    /// Lateral offset (the right lane plus a slow sway).
    pub fn d_at(&self, time_secs: f64) -> f64 {
        let w = std::f64::consts::TAU / self.sway_period_secs;
        -LANE_OFFSET + self.sway_amplitude * (w * time_secs + self.sway_phase).sin()
    }

    fn d_rate_at(&self, time_secs: f64) -> f64 {
        let w = std::f64::consts::TAU / self.sway_period_secs;
        self.sway_amplitude * w * (w * time_secs + self.sway_phase).cos()
    }

    /// The LiDAR pose in the simulation's world frame at `time_secs`.
    pub fn world_from_lidar(&self, street: &Street, time_secs: f64) -> Pose {
        let s = self.s_at(time_secs);
        let d = self.d_at(time_secs);
        let frame = street.frame_at(s);
        let yaw = frame.heading
            + self
                .d_rate_at(time_secs)
                .atan2(self.speed_at(time_secs).max(0.1));
        let (x, y) = frame.offset(d);
        let z = street.surface_height(s, d);
        // Slopes of the ground along the body's forward and left axes, from central differences.
        let h = 0.75;
        let (cos_d, sin_d) = ((yaw - frame.heading).cos(), (yaw - frame.heading).sin());
        let slope_s =
            (street.surface_height(s + h, d) - street.surface_height(s - h, d)) / (2.0 * h);
        let slope_d =
            (street.surface_height(s, d + h) - street.surface_height(s, d - h)) / (2.0 * h);
        let slope_forward = slope_s * cos_d + slope_d * sin_d;
        let slope_left = -slope_s * sin_d + slope_d * cos_d;
        let forward = Vector3::new(yaw.cos(), yaw.sin(), slope_forward).normalize();
        let left_guess = Vector3::new(-yaw.sin(), yaw.cos(), slope_left);
        let up = forward.cross(&left_guess).normalize();
        let left = up.cross(&forward);
        let body = Matrix3::from_columns(&[forward, left, up]);
        let pitch = self.pitch_amplitude * (time_secs * 7.1 + self.speed_phase).sin();
        let roll = self.roll_amplitude * (time_secs * 5.3 + self.sway_phase).sin();
        let sway = nalgebra::Rotation3::from_euler_angles(roll, pitch, 0.0);
        let rotation = body * sway.matrix();
        let position = Vector3::new(x, y, z) + rotation * Vector3::new(0.0, 0.0, MOUNTING_HEIGHT);
        let mut matrix = Matrix4::identity();
        matrix.fixed_view_mut::<3, 3>(0, 0).copy_from(&rotation);
        matrix.fixed_view_mut::<3, 1>(0, 3).copy_from(&position);
        Pose { matrix }
    }
}

/// Scan timestamps, seconds from the first scan: `period` apart with a ±0.5 ms jitter, as the
/// real sensor's spin is not perfectly regular (KITTI's times.txt steps by 0.1036-0.1037 s).
pub fn scan_timestamps(rng: &mut ChaCha8Rng, frames: usize, period_secs: f64) -> Vec<f64> {
    let mut timestamps = Vec::with_capacity(frames);
    for i in 0..frames {
        let jitter = if i == 0 {
            0.0
        } else {
            rng.random_range(-0.0005..0.0005)
        };
        timestamps.push((i as f64 * period_secs + jitter).max(0.0));
    }
    timestamps
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn poses_are_rigid_and_at_mounting_height() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let motion = EgoMotion::random(&mut rng);
        let street = Street::generate(&mut rng, -150.0, 600.0);
        for i in 0..400 {
            let t = i as f64 * 0.1;
            let pose = motion.world_from_lidar(&street, t);
            let r = pose.rotation_matrix();
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-9);
            assert!((r.determinant() - 1.0).abs() < 1e-9);
            let s = motion.s_at(t);
            let ground = street.surface_height(s, motion.d_at(t));
            let height = pose.translation().z - ground;
            assert!((height - MOUNTING_HEIGHT).abs() < 0.02, "height {height}");
            // Speed is the derivative of arc length.
            let ds = (motion.s_at(t + 1e-4) - motion.s_at(t - 1e-4)) / 2e-4;
            assert!((ds - motion.speed_at(t)).abs() < 1e-6);
        }
    }

    #[test]
    fn timestamps_increase() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let timestamps = scan_timestamps(&mut rng, 100, 0.1);
        assert_eq!(timestamps[0], 0.0);
        assert!(
            timestamps
                .windows(2)
                .all(|w| w[1] - w[0] > 0.098 && w[1] - w[0] < 0.102)
        );
    }
}
