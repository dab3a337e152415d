//! The ray-castable scene: primitive shapes with their SemanticKITTI labels and materials, held
//! in a parry3d `Bvh` so that one ray costs a logarithmic traversal, not a loop over shapes.
//!
//! parry3d's `Compound` cannot nest composite shapes, so multi-part objects (a car is body, cabin
//! and wheels) are flattened into their primitives, each a leaf of our own `Bvh` that carries the
//! object's label, instance id and albedo. Ground triangles are leaves too, so the hit triangle
//! gives its own label (road, parking, sidewalk, terrain) without a second lookup.

use parry3d::bounding_volume::Aabb;
use parry3d::math::Vec3A;
use parry3d::math::{Pose as ParryPose, Vector};
use parry3d::partitioning::{Bvh, BvhBuildStrategy, BvhNode};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::{Ball, Capsule, Cone, Cuboid, Triangle};

/// What a ray learns from the surface it hits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Surface {
    /// SemanticKITTI semantic label id.
    pub label: u16,
    /// Instance id (0 for stuff classes); goes into the upper 16 bits of a `.label` value.
    pub instance: u16,
    /// Diffuse reflectivity in 0..1, scaled by the incidence angle to give intensity.
    pub albedo: f32,
}

impl Surface {
    pub fn new(label: u16, instance: u16, albedo: f32) -> Self {
        Self {
            label,
            instance,
            albedo,
        }
    }

    /// The `.label` file value: semantic label in the low 16 bits, instance in the high 16.
    pub fn label_value(&self) -> u32 {
        u32::from(self.label) | (u32::from(self.instance) << 16)
    }
}

/// One convex piece of geometry, in world coordinates.
///
/// Triangles, capsules and balls are stored in world coordinates directly (no pose to apply per
/// ray); cuboids and cones carry a pose because parry defines them around their own origin.
#[derive(Debug, Clone)]
pub enum Primitive {
    Triangle(Triangle),
    Cuboid { shape: Cuboid, pose: ParryPose },
    Capsule(Capsule),
    Ball { shape: Ball, center: Vector },
    Cone { shape: Cone, pose: ParryPose },
}

impl Primitive {
    /// An upright box: `center`, half extents along its own axes, rotated by `yaw` about +z.
    pub fn oriented_box(center: Vector, half_extents: Vector, yaw: f32) -> Self {
        Primitive::Cuboid {
            shape: Cuboid::new(half_extents),
            pose: ParryPose::from_parts(center, parry3d::math::Rotation::from_rotation_z(yaw)),
        }
    }

    /// An upright cone whose base sits at `base` (parry's cones point along +y: rotate to +z).
    pub fn upright_cone(base: Vector, height: f32, radius: f32) -> Self {
        let half = 0.5 * height;
        Primitive::Cone {
            shape: Cone::new(half, radius),
            pose: ParryPose::from_parts(
                base + Vector::new(0.0, 0.0, half),
                parry3d::math::Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2),
            ),
        }
    }

    pub fn aabb(&self) -> Aabb {
        match self {
            Primitive::Triangle(t) => t.local_aabb(),
            Primitive::Cuboid { shape, pose } => shape.aabb(pose),
            Primitive::Capsule(c) => c.local_aabb(),
            Primitive::Ball { shape, center } => shape.aabb(&ParryPose::from_translation(*center)),
            Primitive::Cone { shape, pose } => shape.aabb(pose),
        }
    }

    /// Distance along `ray` (unit direction) to the first hit closer than `max_distance`.
    #[inline]
    pub fn cast(&self, ray: &Ray, max_distance: f32) -> Option<f32> {
        match self {
            Primitive::Triangle(t) => t.cast_local_ray(ray, max_distance, true),
            Primitive::Cuboid { shape, pose } => shape.cast_ray(pose, ray, max_distance, true),
            Primitive::Capsule(c) => c.cast_local_ray(ray, max_distance, true),
            Primitive::Ball { shape, center } => {
                let local = Ray::new(ray.origin - *center, ray.dir);
                shape.cast_local_ray(&local, max_distance, true)
            }
            Primitive::Cone { shape, pose } => shape.cast_ray(pose, ray, max_distance, true),
        }
    }

    /// Unit surface normal facing the ray at a hit `distance` along it. Only the winning hit of
    /// a ray needs a normal, so it is computed once per ray instead of for every candidate leaf.
    pub fn normal_at_hit(&self, ray: &Ray, distance: f32) -> Vector {
        let reach = distance + 1e-3;
        let normal = match self {
            Primitive::Triangle(t) => t.normal(),
            Primitive::Cuboid { shape, pose } => shape
                .cast_ray_and_get_normal(pose, ray, reach, true)
                .map(|hit| hit.normal),
            Primitive::Capsule(c) => c
                .cast_local_ray_and_get_normal(ray, reach, true)
                .map(|hit| hit.normal),
            Primitive::Ball { center, .. } => {
                Some((ray.point_at(distance) - *center).normalize_or_zero())
            }
            Primitive::Cone { shape, pose } => shape
                .cast_ray_and_get_normal(pose, ray, reach, true)
                .map(|hit| hit.normal),
        };
        let normal = normal.unwrap_or(-ray.dir);
        if normal.dot(ray.dir) > 0.0 {
            -normal
        } else {
            normal
        }
    }
}

/// A primitive and the surface it belongs to.
#[derive(Debug, Clone)]
pub struct Part {
    pub primitive: Primitive,
    pub surface: Surface,
}

impl Part {
    pub fn new(primitive: Primitive, surface: Surface) -> Self {
        Self { primitive, surface }
    }
}

/// The first surface along a ray.
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    pub distance: f32,
    /// Unit normal facing the ray.
    pub normal: Vector,
    pub surface: Surface,
}

/// Parts behind a bounding-volume hierarchy.
#[derive(Debug, Clone)]
pub struct PartSet {
    parts: Vec<Part>,
    bvh: Bvh,
}

impl PartSet {
    /// Builds the hierarchy with parry's binned SAH builder (leaf `i` is `parts[i]`).
    pub fn new(parts: Vec<Part>) -> Self {
        let aabbs: Vec<Aabb> = parts.iter().map(|part| part.primitive.aabb()).collect();
        let bvh = if aabbs.is_empty() {
            Bvh::new()
        } else {
            Bvh::from_leaves(BvhBuildStrategy::Binned, &aabbs)
        };
        Self { parts, bvh }
    }

    pub fn parts(&self) -> &[Part] {
        &self.parts
    }

    pub fn len(&self) -> usize {
        self.parts.len()
    }

    pub fn is_empty(&self) -> bool {
        self.parts.is_empty()
    }

    /// Nearest hit closer than `max_distance`: the leaf index and distance, without a normal.
    ///
    /// This is `Bvh::cast_ray` with the node test written out here so that it inlines into the
    /// traversal (parry's own node test is an out-of-line call, a quarter of a sweep's time).
    #[inline]
    pub fn cast(&self, ray: &Ray, max_distance: f32) -> Option<(u32, f32)> {
        if self.parts.is_empty() {
            return None;
        }
        let origin = Vec3A::from(ray.origin);
        let inverse = Vec3A::from(ray.dir.map(|v| {
            if v.abs() < f32::EPSILON {
                v.signum() / f32::EPSILON
            } else {
                1.0 / v
            }
        }));
        self.bvh
            .find_best(
                max_distance,
                |node: &BvhNode, _| {
                    let t1 = (Vec3A::from(node.mins()) - origin) * inverse;
                    let t2 = (Vec3A::from(node.maxs()) - origin) * inverse;
                    let near = t1.min(t2).max_element();
                    let far = t1.max(t2).min_element();
                    if far >= near && far >= 0.0 {
                        near
                    } else {
                        f32::MAX
                    }
                },
                |leaf, best| self.parts[leaf as usize].primitive.cast(ray, best),
            )
            .filter(|(_, distance)| *distance < max_distance)
    }

    /// The full hit (normal and surface) for a leaf that `cast` returned.
    pub fn hit(&self, leaf: u32, ray: &Ray, distance: f32) -> Hit {
        let part = &self.parts[leaf as usize];
        Hit {
            distance,
            normal: part.primitive.normal_at_hit(ray, distance),
            surface: part.surface,
        }
    }
}

/// The part a ray hit: which hierarchy of a [`cast_scene`] list, and which leaf in it.
pub type PartKey = (usize, u32);

/// Casts `ray` against several hierarchies in turn, each limited to the nearest hit so far, and
/// returns the nearest hit and its part.
///
/// Keeping the ground, the static objects and the per-scan moving parts in separate hierarchies
/// lets the moving parts change without rebuilding the static ones. `hint` is a part that a
/// neighbouring ray hit: neighbouring rays of a sweep usually hit the same part, so testing it
/// first gives a tight distance bound that prunes most of every hierarchy's traversal. The hint
/// only speeds the search up; the nearest hit is found either way.
#[inline]
pub fn cast_scene(
    sets: &[&PartSet],
    ray: &Ray,
    max_distance: f32,
    hint: Option<PartKey>,
) -> Option<(PartKey, Hit)> {
    let mut best: Option<(PartKey, f32)> = None;
    let mut limit = max_distance;
    if let Some((k, leaf)) = hint
        && let Some(part) = sets.get(k).and_then(|set| set.parts.get(leaf as usize))
        && let Some(distance) = part.primitive.cast(ray, limit)
    {
        best = Some(((k, leaf), distance));
        limit = distance;
    }
    for (k, set) in sets.iter().enumerate() {
        if let Some((leaf, distance)) = set.cast(ray, limit) {
            best = Some(((k, leaf), distance));
            limit = distance;
        }
    }
    best.map(|((k, leaf), distance)| ((k, leaf), sets[k].hit(leaf, ray, distance)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn surface(label: u16) -> Surface {
        Surface::new(label, 0, 0.5)
    }

    #[test]
    fn nearest_of_several_shapes_wins_with_facing_normal() {
        let parts = vec![
            Part::new(
                Primitive::oriented_box(
                    Vector::new(10.0, 0.0, 0.0),
                    Vector::new(0.5, 2.0, 2.0),
                    0.3,
                ),
                surface(50),
            ),
            Part::new(
                Primitive::Ball {
                    shape: Ball::new(1.0),
                    center: Vector::new(5.0, 0.0, 0.0),
                },
                surface(70),
            ),
            Part::new(
                Primitive::Capsule(Capsule::new(
                    Vector::new(3.0, 0.0, -1.0),
                    Vector::new(3.0, 0.0, 1.0),
                    0.2,
                )),
                surface(80),
            ),
            Part::new(
                Primitive::Triangle(Triangle::new(
                    Vector::new(-5.0, -5.0, -1.0),
                    Vector::new(20.0, -5.0, -1.0),
                    Vector::new(-5.0, 20.0, -1.0),
                )),
                surface(40),
            ),
        ];
        let statics = PartSet::new(parts);
        let empty = PartSet::new(Vec::new());
        let ray = Ray::new(Vector::ZERO, Vector::X);
        let (key, hit) = cast_scene(&[&empty, &statics], &ray, 100.0, None).unwrap();
        // A hint at any part gives the same answer.
        for leaf in 0..4 {
            let (hinted_key, hinted) =
                cast_scene(&[&empty, &statics], &ray, 100.0, Some((1, leaf))).unwrap();
            assert_eq!(hinted_key, key);
            assert_eq!(hinted.distance, hit.distance);
        }
        assert_eq!(hit.surface.label, 80);
        assert!((hit.distance - 2.8).abs() < 1e-4);
        assert!((hit.normal - Vector::new(-1.0, 0.0, 0.0)).length() < 1e-4);
        let down = Ray::new(Vector::ZERO, Vector::new(0.0, 0.0, -1.0));
        let (_, hit) = cast_scene(&[&empty, &statics], &down, 100.0, Some((1, 0))).unwrap();
        assert_eq!(hit.surface.label, 40);
        assert!((hit.distance - 1.0).abs() < 1e-5);
        assert!(hit.normal.z > 0.999);
        let up = Ray::new(Vector::ZERO, Vector::Z);
        assert!(cast_scene(&[&empty, &statics], &up, 100.0, Some((1, 1))).is_none());
        // A moving part in front of the static ones wins; one behind them does not.
        let dynamics = PartSet::new(vec![Part::new(
            Primitive::Ball {
                shape: Ball::new(0.5),
                center: Vector::new(2.0, 0.0, 0.0),
            },
            surface(254),
        )]);
        assert_eq!(
            cast_scene(&[&dynamics, &statics], &ray, 100.0, None)
                .unwrap()
                .1
                .surface
                .label,
            254
        );
        let far = PartSet::new(vec![Part::new(
            Primitive::Ball {
                shape: Ball::new(0.5),
                center: Vector::new(30.0, 0.0, 0.0),
            },
            surface(252),
        )]);
        assert_eq!(
            cast_scene(&[&far, &statics], &ray, 100.0, Some((0, 0)))
                .unwrap()
                .1
                .surface
                .label,
            80
        );
    }
}
