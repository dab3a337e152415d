//! Geometry vocabulary shared by every stage. Points are `f32` (what the datasets store and what
//! the model consumes); poses are `f64` so that composing thousands of them along a sequence does
//! not drift.

use nalgebra::{Matrix3, Matrix4, UnitQuaternion, Vector3};

/// A point in metres.
pub type Point = [f32; 3];

/// The largest coordinate magnitude a scan, map or pose may have, metres. No LiDAR measures
/// beyond a few hundred metres and no driving log spans 100 km from its origin; a larger
/// value is corrupt input (a `1e30` would pass every later stage as a finite number).
pub const MAX_COORDINATE_M: f64 = 1.0e5;

/// The index and value of the first point that is non-finite or beyond
/// [`MAX_COORDINATE_M`], if any.
pub fn first_bad_point(points: &[Point]) -> Option<(usize, Point)> {
    points
        .iter()
        .position(|p| {
            p.iter()
                .any(|c| !c.is_finite() || (*c as f64).abs() > MAX_COORDINATE_M)
        })
        .map(|i| (i, points[i]))
}

/// A rigid transform `target_from_source`, stored as a 4×4 homogeneous matrix in `f64`.
///
/// KITTI's poses are 3×4 matrices that are only approximately orthonormal; we keep them as given
/// (so that `Tr⁻¹·P·Tr` matches the devkit to the last digit) and extract a unit quaternion only
/// where a message needs one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub matrix: Matrix4<f64>,
}

impl Default for Pose {
    fn default() -> Self {
        Self::identity()
    }
}

impl Pose {
    pub fn identity() -> Self {
        Self {
            matrix: Matrix4::identity(),
        }
    }

    /// From the 12 numbers of a row-major 3×4 matrix (KITTI's `poses.txt` and `calib.txt` layout).
    pub fn from_row_major_3x4(values: &[f64; 12]) -> Self {
        let mut matrix = Matrix4::identity();
        for r in 0..3 {
            for c in 0..4 {
                matrix[(r, c)] = values[r * 4 + c];
            }
        }
        Self { matrix }
    }

    /// The 12 numbers of the top 3×4 block, row-major.
    pub fn to_row_major_3x4(&self) -> [f64; 12] {
        let mut out = [0.0; 12];
        for r in 0..3 {
            for c in 0..4 {
                out[r * 4 + c] = self.matrix[(r, c)];
            }
        }
        out
    }

    pub fn from_translation_rotation(
        translation: Vector3<f64>,
        rotation: UnitQuaternion<f64>,
    ) -> Self {
        let mut matrix = rotation.to_homogeneous();
        matrix[(0, 3)] = translation.x;
        matrix[(1, 3)] = translation.y;
        matrix[(2, 3)] = translation.z;
        Self { matrix }
    }

    pub fn translation(&self) -> Vector3<f64> {
        Vector3::new(
            self.matrix[(0, 3)],
            self.matrix[(1, 3)],
            self.matrix[(2, 3)],
        )
    }

    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        self.matrix.fixed_view::<3, 3>(0, 0).into_owned()
    }

    /// The nearest unit quaternion to the rotation block (robust to KITTI's slightly
    /// non-orthonormal matrices).
    pub fn rotation(&self) -> UnitQuaternion<f64> {
        let rot = nalgebra::Rotation3::from_matrix_eps(
            &self.rotation_matrix(),
            1e-12,
            100,
            nalgebra::Rotation3::identity(),
        );
        UnitQuaternion::from_rotation_matrix(&rot)
    }

    /// `self ∘ other`: if `self` is `a_from_b` and `other` is `b_from_c`, the result is `a_from_c`.
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            matrix: self.matrix * other.matrix,
        }
    }

    /// The general 4×4 inverse (KITTI matrices are not exactly rigid). `None` if singular.
    pub fn inverse(&self) -> Option<Pose> {
        self.matrix.try_inverse().map(|matrix| Pose { matrix })
    }

    pub fn transform_point(&self, p: Point) -> Point {
        let m = &self.matrix;
        let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
        [
            (m[(0, 0)] * x + m[(0, 1)] * y + m[(0, 2)] * z + m[(0, 3)]) as f32,
            (m[(1, 0)] * x + m[(1, 1)] * y + m[(1, 2)] * z + m[(1, 3)]) as f32,
            (m[(2, 0)] * x + m[(2, 1)] * y + m[(2, 2)] * z + m[(2, 3)]) as f32,
        ]
    }
}

/// Integer coordinates of a cubic voxel: `floor(p / voxel_size)` per axis.
pub type VoxelKey = [i32; 3];

/// The voxel holding `p` for cubes of edge `voxel_size`.
pub fn voxel_at_point(p: Point, voxel_size: f32) -> VoxelKey {
    [
        (p[0] / voxel_size).floor() as i32,
        (p[1] / voxel_size).floor() as i32,
        (p[2] / voxel_size).floor() as i32,
    ]
}

/// Euclidean norm of a point.
pub fn norm(p: Point) -> f32 {
    (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()
}

/// Test clouds: `n` points uniform in the box `[-half, half)` on each axis, each drawn x, y, z
/// in turn from `rng`, so that tests seeded alike see the same clouds.
#[cfg(test)]
pub(crate) fn uniform_box_cloud(rng: &mut impl rand::Rng, n: usize, half: Point) -> Vec<Point> {
    (0..n)
        .map(|_| half.map(|h| rng.random_range(-h..h)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compose_and_inverse_round_trip() {
        let pose = Pose::from_translation_rotation(
            Vector3::new(1.0, -2.0, 3.0),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.7),
        );
        let back = pose.compose(&pose.inverse().unwrap());
        assert!((back.matrix - Matrix4::identity()).norm() < 1e-12);
        let p = pose.transform_point([0.5, 0.25, -1.0]);
        let q = pose.inverse().unwrap().transform_point(p);
        assert!(
            (q[0] - 0.5).abs() < 1e-6 && (q[1] - 0.25).abs() < 1e-6 && (q[2] + 1.0).abs() < 1e-6
        );
        let r = pose.rotation();
        assert!((r.to_rotation_matrix().matrix() - pose.rotation_matrix()).norm() < 1e-9);
    }

    #[test]
    fn voxel_keys_floor_negative_coordinates() {
        assert_eq!(voxel_at_point([-0.05, 0.05, 0.1], 0.1), [-1, 0, 1]);
    }
}
