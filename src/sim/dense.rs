//! Dense ground truth: the static scene's surfaces sampled directly from the shapes, an oracle for
//! the map builder ("what a perfect sensor driving this trajectory could have seen").
//!
//! A sample is kept when it lies within `radius` (horizontally) of some scan position and has a
//! clear line of sight, within the HDL-64E's field of view and range, from at least one of a few
//! scan poses near it. The line-of-sight test also drops samples buried inside another solid
//! (ground under a building, a trunk inside its canopy): their ray meets the solid's surface first. Sampling is a fixed lattice per surface, so no randomness is involved.

use nalgebra::Vector3;
use parry3d::math::{Pose as ParryPose, Vector};
use parry3d::query::Ray;
use rayon::prelude::*;

use super::sensor::{Hdl64e, SensorScan};
use super::world::{Part, PartSet, Primitive};
use crate::geometry::Pose;

/// Edge of the cells of the reach map, metres.
const CELL: f64 = 2.0;

/// For every cell near the trajectory, the scan closest to the cell's centre.
struct Reach {
    origin: (f64, f64),
    width: usize,
    height: usize,
    nearest: Vec<u32>,
    positions: Vec<Vector3<f64>>,
    radius: f64,
}

impl Reach {
    fn new(positions: Vec<Vector3<f64>>, radius: f64) -> Self {
        let (mut lo, mut hi) = ((f64::MAX, f64::MAX), (f64::MIN, f64::MIN));
        for p in &positions {
            lo = (lo.0.min(p.x), lo.1.min(p.y));
            hi = (hi.0.max(p.x), hi.1.max(p.y));
        }
        let origin = (lo.0 - radius - CELL, lo.1 - radius - CELL);
        let width = ((hi.0 - lo.0 + 2.0 * radius) / CELL).ceil() as usize + 3;
        let height = ((hi.1 - lo.1 + 2.0 * radius) / CELL).ceil() as usize + 3;
        let mut nearest = vec![u32::MAX; width * height];
        let mut best = vec![f64::MAX; width * height];
        let span = (radius / CELL).ceil() as i64 + 1;
        for (index, p) in positions.iter().enumerate() {
            let cx = ((p.x - origin.0) / CELL) as i64;
            let cy = ((p.y - origin.1) / CELL) as i64;
            for y in (cy - span).max(0)..(cy + span + 1).min(height as i64) {
                for x in (cx - span).max(0)..(cx + span + 1).min(width as i64) {
                    let center = (
                        origin.0 + (x as f64 + 0.5) * CELL,
                        origin.1 + (y as f64 + 0.5) * CELL,
                    );
                    let distance = (center.0 - p.x).powi(2) + (center.1 - p.y).powi(2);
                    let cell = y as usize * width + x as usize;
                    if distance < best[cell] {
                        best[cell] = distance;
                        nearest[cell] = index as u32;
                    }
                }
            }
        }
        Self {
            origin,
            width,
            height,
            nearest,
            positions,
            radius,
        }
    }

    /// The scan nearest to `point` if `point` is within `radius` of it.
    fn nearest_scan(&self, point: Vector) -> Option<usize> {
        let x = ((f64::from(point.x) - self.origin.0) / CELL).floor();
        let y = ((f64::from(point.y) - self.origin.1) / CELL).floor();
        if x < 0.0 || y < 0.0 || x >= self.width as f64 || y >= self.height as f64 {
            return None;
        }
        let index = self.nearest[y as usize * self.width + x as usize];
        let position = self.positions.get(index as usize)?;
        let distance =
            (position.x - f64::from(point.x)).powi(2) + (position.y - f64::from(point.y)).powi(2);
        (distance <= self.radius * self.radius).then_some(index as usize)
    }
}

/// Samples of a surface on a lattice of about `spacing` metres, appended to `out`.
fn sample_part(part: &Part, spacing: f32, out: &mut Vec<Vector>) {
    match &part.primitive {
        Primitive::Triangle(t) => {
            // The lattice steps along the edges a→b and a→c, so those set its resolution.
            let longest = (t.b - t.a).length().max((t.c - t.a).length());
            let n = (longest / spacing).ceil().max(1.0) as usize;
            let (u, v) = ((t.b - t.a) / n as f32, (t.c - t.a) / n as f32);
            // Centroids of the n² sub-triangles: no sample lies on an edge shared with a neighbour.
            for i in 0..n {
                for j in 0..n - i {
                    out.push(t.a + u * (i as f32 + 1.0 / 3.0) + v * (j as f32 + 1.0 / 3.0));
                    if i + j + 1 < n {
                        out.push(t.a + u * (i as f32 + 2.0 / 3.0) + v * (j as f32 + 2.0 / 3.0));
                    }
                }
            }
        }
        Primitive::Cuboid { shape, pose } => {
            let h = shape.half_extents;
            // Every face but the bottom one, which rests on or under the ground.
            let faces = [
                (Vector::X, Vector::Y, Vector::Z, h.x, h.y, h.z),
                (-Vector::X, Vector::Y, Vector::Z, h.x, h.y, h.z),
                (Vector::Y, Vector::X, Vector::Z, h.y, h.x, h.z),
                (-Vector::Y, Vector::X, Vector::Z, h.y, h.x, h.z),
                (Vector::Z, Vector::X, Vector::Y, h.z, h.x, h.y),
            ];
            for (normal, u, v, offset, hu, hv) in faces {
                lattice_2d(pose, normal * offset, u, v, hu, hv, spacing, out);
            }
        }
        Primitive::Capsule(c) => {
            let axis = c.segment.b - c.segment.a;
            let length = axis.length();
            let direction = axis.normalize_or_zero();
            let (e1, e2) = direction.any_orthonormal_pair();
            let around = ((std::f32::consts::TAU * c.radius / spacing).ceil() as usize).max(6);
            let along = ((length / spacing).ceil() as usize).max(1);
            for i in 0..along {
                let center = c.segment.a + axis * ((i as f32 + 0.5) / along as f32);
                for k in 0..around {
                    let angle =
                        std::f32::consts::TAU * (k as f32 + 0.5 * (i % 2) as f32) / around as f32;
                    out.push(center + (e1 * angle.cos() + e2 * angle.sin()) * c.radius);
                }
            }
            // The upper cap; the lower one is buried in the ground.
            sphere_points(c.segment.b, c.radius, spacing, Some(direction), out);
        }
        Primitive::Ball { shape, center } => {
            sphere_points(*center, shape.radius, spacing, None, out)
        }
        Primitive::Cone { shape, pose } => {
            let rings = ((2.0 * shape.half_height / spacing).ceil() as usize).max(1);
            for i in 0..rings {
                let f = (i as f32 + 0.5) / rings as f32;
                let radius = shape.radius * (1.0 - f);
                let y = -shape.half_height + 2.0 * shape.half_height * f;
                let around = ((std::f32::consts::TAU * radius / spacing).ceil() as usize).max(3);
                for k in 0..around {
                    let angle = std::f32::consts::TAU * k as f32 / around as f32;
                    out.push(pose.transform_point(Vector::new(
                        radius * angle.cos(),
                        y,
                        radius * angle.sin(),
                    )));
                }
            }
        }
    }
}

/// Cell centres of a `2hu × 2hv` rectangle at `center` spanned by unit vectors `u`, `v`.
#[allow(clippy::too_many_arguments)]
fn lattice_2d(
    pose: &ParryPose,
    center: Vector,
    u: Vector,
    v: Vector,
    hu: f32,
    hv: f32,
    spacing: f32,
    out: &mut Vec<Vector>,
) {
    let nu = ((2.0 * hu / spacing).ceil() as usize).max(1);
    let nv = ((2.0 * hv / spacing).ceil() as usize).max(1);
    for i in 0..nu {
        let a = -hu + 2.0 * hu * (i as f32 + 0.5) / nu as f32;
        for j in 0..nv {
            let b = -hv + 2.0 * hv * (j as f32 + 0.5) / nv as f32;
            out.push(pose.transform_point(center + u * a + v * b));
        }
    }
}

/// A Fibonacci lattice on a sphere (or, with `hemisphere`, on the half facing that direction).
fn sphere_points(
    center: Vector,
    radius: f32,
    spacing: f32,
    hemisphere: Option<Vector>,
    out: &mut Vec<Vector>,
) {
    let area = 4.0 * std::f32::consts::PI * radius * radius;
    let count = ((area / (spacing * spacing)).ceil() as usize).max(8);
    let golden = std::f32::consts::PI * (3.0 - 5.0f32.sqrt());
    for i in 0..count {
        let z = 1.0 - 2.0 * (i as f32 + 0.5) / count as f32;
        let r = (1.0 - z * z).max(0.0).sqrt();
        let angle = golden * i as f32;
        let direction = Vector::new(r * angle.cos(), r * angle.sin(), z);
        if hemisphere.is_some_and(|axis| direction.dot(axis) < 0.0) {
            continue;
        }
        out.push(center + direction * radius);
    }
}

/// Whether the sensor at `world_from_lidar` sees `point` (in its field of view and range, with
/// nothing static in between). `occluder` is the part that hid the previous sample of the same
/// surface from this viewpoint: neighbouring samples are usually hidden by the same part, so
/// testing it first settles most hidden samples without a traversal.
fn visible_from(
    statics: &[&PartSet],
    sensor: &Hdl64e,
    world_from_lidar: &Pose,
    point: Vector,
    occluder: &mut Option<(usize, u32)>,
) -> bool {
    let origin = world_from_lidar.translation();
    let offset = Vector3::new(f64::from(point.x), f64::from(point.y), f64::from(point.z)) - origin;
    let distance = offset.norm();
    if distance < f64::from(sensor.min_range) || distance > f64::from(sensor.max_range) {
        return false;
    }
    // Elevation in the sensor frame against the top and bottom beams (compared as sines).
    let sin_elevation = world_from_lidar.rotation_matrix().column(2).dot(&offset) / distance;
    let top = sensor.elevations[0] + 0.002;
    let bottom = sensor.elevations[sensor.elevations.len() - 1] - 0.002;
    if sin_elevation > top.sin() || sin_elevation < bottom.sin() {
        return false;
    }
    let direction = offset / distance;
    let ray = Ray::new(
        Vector::new(origin.x as f32, origin.y as f32, origin.z as f32),
        Vector::new(direction.x as f32, direction.y as f32, direction.z as f32),
    );
    let limit = distance as f32 - 0.03;
    if let Some((k, leaf)) = *occluder
        && let Some(part) = statics
            .get(k)
            .and_then(|set| set.parts().get(leaf as usize))
        && part.primitive.cast(&ray, limit).is_some()
    {
        return false;
    }
    for (k, set) in statics.iter().enumerate() {
        if let Some((leaf, _)) = set.cast(&ray, limit) {
            *occluder = Some((k, leaf));
            return false;
        }
    }
    true
}

/// The dense ground truth in the simulation's world frame; intensity is the surface's albedo.
/// `statics` are the hierarchies whose surfaces are sampled and which occlude.
pub fn sample(
    statics: &[&PartSet],
    sensor: &Hdl64e,
    world_from_lidar: &[Pose],
    spacing: f32,
    radius: f64,
) -> SensorScan {
    if world_from_lidar.is_empty() {
        return SensorScan::default();
    }
    let positions: Vec<Vector3<f64>> = world_from_lidar.iter().map(Pose::translation).collect();
    let step = if positions.len() > 1 {
        let length: f64 = positions.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
        (length / (positions.len() - 1) as f64).max(0.05)
    } else {
        1.0
    };
    // Viewpoints: the nearest scan, its neighbours (which see what falls just outside the nearest
    // one's vertical field of view) and scans 15 m and 30 m further along the drive each way.
    let hop = ((15.0 / step).round() as i64).max(4);
    let offsets = [0, -1, 1, -3, 3, -hop, hop, -2 * hop, 2 * hop];
    let reach = Reach::new(positions, radius);
    let last = world_from_lidar.len() - 1;
    let parts: Vec<&Part> = statics.iter().flat_map(|set| set.parts()).collect();
    let chunks: Vec<SensorScan> = parts
        .par_iter()
        .map(|part| {
            let mut candidates = Vec::new();
            sample_part(part, spacing, &mut candidates);
            let mut kept = SensorScan::default();
            let intensity = (part.surface.albedo * 100.0).round() / 100.0;
            let mut occluders = [None; 9];
            for point in candidates {
                let Some(nearest) = reach.nearest_scan(point) else {
                    continue;
                };
                let seen = offsets
                    .iter()
                    .zip(occluders.iter_mut())
                    .any(|(&offset, occluder)| {
                        let view = nearest as i64 + offset;
                        (0..=last as i64).contains(&view)
                            && visible_from(
                                statics,
                                sensor,
                                &world_from_lidar[view as usize],
                                point,
                                occluder,
                            )
                    });
                if seen {
                    kept.points.push([point.x, point.y, point.z, intensity]);
                    kept.labels.push(part.surface.label_value());
                }
            }
            kept
        })
        .collect();
    SensorScan::concatenate(chunks)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::world::Surface;
    use parry3d::shape::{Ball, Capsule, Triangle};

    #[test]
    fn lattices_cover_surfaces_at_the_requested_spacing() {
        let surface = Surface::new(40, 0, 0.3);
        let triangle = Part::new(
            Primitive::Triangle(Triangle::new(
                Vector::ZERO,
                Vector::new(1.0, 0.0, 0.0),
                Vector::new(0.0, 1.0, 0.0),
            )),
            surface,
        );
        let mut points = Vec::new();
        sample_part(&triangle, 0.1, &mut points);
        assert_eq!(points.len(), 100);
        assert!(
            points
                .iter()
                .all(|p| p.x > 0.0 && p.y > 0.0 && p.x + p.y < 1.0 && p.z == 0.0)
        );
        let mut points = Vec::new();
        let ball = Part::new(
            Primitive::Ball {
                shape: Ball::new(1.0),
                center: Vector::new(0.0, 0.0, 5.0),
            },
            surface,
        );
        sample_part(&ball, 0.1, &mut points);
        assert!((points.len() as f32 - 4.0 * std::f32::consts::PI / 0.01).abs() < 2.0);
        assert!(
            points
                .iter()
                .all(|p| ((*p - Vector::new(0.0, 0.0, 5.0)).length() - 1.0).abs() < 1e-5)
        );
        let mut points = Vec::new();
        let cuboid = Part::new(
            Primitive::oriented_box(Vector::ZERO, Vector::new(1.0, 0.5, 0.5), 0.7),
            surface,
        );
        sample_part(&cuboid, 0.1, &mut points);
        // Five faces: 2 of 1×1 m, 2 of 2×1 m, a 2×1 m top: 800 samples of 1 cm².
        assert_eq!(points.len(), 800);
        let mut points = Vec::new();
        let capsule = Part::new(
            Primitive::Capsule(Capsule::new(Vector::ZERO, Vector::new(0.0, 0.0, 2.0), 0.1)),
            surface,
        );
        sample_part(&capsule, 0.05, &mut points);
        assert!(
            points
                .iter()
                .all(|p| (p.x * p.x + p.y * p.y).sqrt() <= 0.1 + 1e-5)
        );
    }

    #[test]
    fn hidden_and_far_samples_are_dropped() {
        let surface = Surface::new(40, 0, 0.3);
        let ground = |a: Vector, b: Vector, c: Vector| {
            Part::new(Primitive::Triangle(Triangle::new(a, b, c)), surface)
        };
        let wall = Part::new(
            Primitive::oriented_box(
                Vector::new(10.0, 0.0, 1.0),
                Vector::new(0.2, 30.0, 3.0),
                0.0,
            ),
            Surface::new(50, 0, 0.4),
        );
        let statics = PartSet::new(vec![
            ground(
                Vector::new(-60.0, -60.0, 0.0),
                Vector::new(60.0, -60.0, 0.0),
                Vector::new(60.0, 60.0, 0.0),
            ),
            ground(
                Vector::new(-60.0, -60.0, 0.0),
                Vector::new(60.0, 60.0, 0.0),
                Vector::new(-60.0, 60.0, 0.0),
            ),
            wall,
        ]);
        let sensor = Hdl64e::kitti(360).unwrap();
        let mut pose = Pose::identity();
        pose.matrix[(2, 3)] = 1.73;
        let cloud = sample(&[&statics], &sensor, &[pose], 0.25, 30.0);
        assert!(!cloud.points.is_empty());
        for p in &cloud.points {
            assert!((p[0] * p[0] + p[1] * p[1]).sqrt() <= 30.0 + 2.0);
            // Nothing behind the wall, nothing under it, nothing of its far face.
            assert!(p[0] <= 10.2 + 1e-3, "{p:?}");
        }
        // The wall's face towards the sensor is there, but not above the +2° beam.
        let wall_points: Vec<_> = cloud
            .points
            .iter()
            .zip(&cloud.labels)
            .filter(|(_, l)| **l == 50)
            .collect();
        assert!(!wall_points.is_empty());
        assert!(wall_points.iter().all(|(p, _)| {
            let horizontal = (p[0] * p[0] + p[1] * p[1]).sqrt();
            p[2] < 1.73 + horizontal * 2.2f32.to_radians().tan()
        }));
    }
}
