//! Procedural generation of the static street scene along the whole drive: ground mesh, building
//! façades with setbacks and gaps, parked cars, poles, signs, trees, fences, hedges, cones.
//!
//! Each kind of object draws from its own seeded random stream, so that changing how (say) trees
//! are placed does not move every building of every seed.

use parry3d::math::Vector;
use parry3d::shape::{Ball, Capsule, Triangle};
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::actors::{self, Actor, CarShape, person_parts};
use super::clutter;
use super::domain::Domain;
use super::semantic;
use super::street::{GroundKind, PARKING_INNER, ROAD_HALF_WIDTH, SIDEWALK_OUTER, Street};
use super::world::{Part, PartSet, Primitive, Surface};

/// Length of a ground-mesh row along the street, metres.
const GROUND_ROW: f64 = 1.0;

/// Derives an independent stream seed from the user's seed and a stream tag (SplitMix64).
pub fn stream_seed(seed: u64, stream: u64) -> u64 {
    let mut z = seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn stream(seed: u64, tag: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(stream_seed(seed, tag))
}

/// A part and the arc length of the object it belongs to.
type TaggedPart = (f32, Part);

/// Static parts sorted by the arc length of the object they belong to, so that the parts near a
/// stretch of the street are one contiguous slice.
#[derive(Debug, Clone, Default)]
pub struct PartsAlong {
    parts: Vec<Part>,
    s: Vec<f32>,
}

impl PartsAlong {
    fn new(tagged: Vec<TaggedPart>) -> Self {
        let mut tagged = tagged;
        tagged.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (s, parts) = tagged.into_iter().unzip();
        Self { parts, s }
    }

    #[cfg(test)]
    pub fn parts(&self) -> &[Part] {
        &self.parts
    }

    pub fn len(&self) -> usize {
        self.parts.len()
    }

    /// A hierarchy over the parts of objects placed at arc lengths `s_lo..s_hi`.
    pub fn window(&self, s_lo: f64, s_hi: f64) -> PartSet {
        let start = self.s.partition_point(|&s| f64::from(s) < s_lo);
        let end = self.s.partition_point(|&s| f64::from(s) < s_hi);
        PartSet::new(self.parts[start..end].to_vec())
    }

    /// A hierarchy over every part.
    pub fn all(&self) -> PartSet {
        PartSet::new(self.parts.clone())
    }
}

/// The generated world: the street, its static parts and the moving actors.
#[derive(Debug, Clone)]
pub struct Scene {
    pub street: Street,
    /// The ground mesh's triangles.
    pub ground: PartsAlong,
    /// Every other static part.
    pub objects: PartsAlong,
    pub actors: Vec<Actor>,
}

/// Places objects given in street coordinates.
pub(super) struct Placer<'a> {
    street: &'a Street,
    pub(super) parts: Vec<Part>,
    /// Arc length of the object each part belongs to (filled by `mark`).
    part_s: Vec<f32>,
    next_instance: u16,
}

impl Placer<'_> {
    pub(super) fn ground(&self, s: f64, d: f64) -> Vector {
        let (x, y) = self.street.to_world(s, d);
        Vector::new(x as f32, y as f32, self.street.surface_height(s, d) as f32)
    }

    pub(super) fn heading(&self, s: f64) -> f32 {
        self.street.frame_at(s).heading as f32
    }

    /// Records that the parts added since the last mark belong to an object at arc length `s`.
    pub(super) fn mark(&mut self, s: f64) {
        self.part_s.resize(self.parts.len(), s as f32);
    }

    pub(super) fn instance(&mut self) -> u16 {
        let id = self.next_instance;
        self.next_instance = if id == u16::MAX { 1 } else { id + 1 };
        id
    }

    /// A box aligned with the street, centred at street coordinates `at = (s, d)`, `size =
    /// (along, across)` metres wide and `height` tall, its bottom at world height `bottom`.
    pub(super) fn street_box(
        &mut self,
        at: (f64, f64),
        size: (f64, f64),
        bottom: f32,
        height: f32,
        surface: Surface,
    ) {
        let ((s, d), (along, across)) = (at, size);
        let base = self.ground(s, d);
        let center = Vector::new(base.x, base.y, bottom + 0.5 * height);
        let half = Vector::new(0.5 * along as f32, 0.5 * across as f32, 0.5 * height);
        self.parts.push(Part::new(
            Primitive::oriented_box(center, half, self.heading(s)),
            surface,
        ));
        self.mark(s);
    }

    pub(super) fn vertical_capsule(
        &mut self,
        s: f64,
        d: f64,
        height: f32,
        radius: f32,
        surface: Surface,
    ) {
        let base = self.ground(s, d);
        self.parts.push(Part::new(
            Primitive::Capsule(Capsule::new(
                base + Vector::new(0.0, 0.0, radius - 0.3),
                base + Vector::new(0.0, 0.0, height - radius),
                radius,
            )),
            surface,
        ));
        self.mark(s);
    }

    pub(super) fn ball(&mut self, center: Vector, radius: f32, surface: Surface) {
        self.parts.push(Part::new(
            Primitive::Ball {
                shape: Ball::new(radius),
                center,
            },
            surface,
        ));
    }

    fn tree(&mut self, rng: &mut ChaCha8Rng, s: f64, d: f64) {
        let trunk_height = rng.random_range(2.0..3.6);
        let trunk_radius = rng.random_range(0.11..0.25);
        self.vertical_capsule(
            s,
            d,
            trunk_height,
            trunk_radius,
            Surface::new(semantic::TRUNK, 0, 0.4),
        );
        let base = self.ground(s, d);
        let crown = rng.random_range(1.5..2.9);
        let leaves = Surface::new(semantic::VEGETATION, 0, rng.random_range(0.45..0.65));
        let top = base + Vector::new(0.0, 0.0, trunk_height + 0.7 * crown);
        self.ball(top, crown, leaves);
        for _ in 0..rng.random_range(0..3) {
            let offset = Vector::new(
                rng.random_range(-1.0..1.0) * crown,
                rng.random_range(-1.0..1.0) * crown,
                rng.random_range(-0.5..0.4) * crown,
            );
            self.ball(top + offset, crown * rng.random_range(0.55..0.8), leaves);
        }
        self.mark(s);
    }

    fn bush(&mut self, rng: &mut ChaCha8Rng, s: f64, d: f64) {
        let radius = rng.random_range(0.5..1.3);
        let base = self.ground(s, d);
        let leaves = Surface::new(semantic::VEGETATION, 0, rng.random_range(0.45..0.6));
        self.ball(base + Vector::new(0.0, 0.0, 0.4 * radius), radius, leaves);
        self.mark(s);
    }
}

/// Stretches `(start, end)` of arc length where a side of the street has a parking strip.
fn parking_stretches(rng: &mut ChaCha8Rng, s_lo: f64, s_hi: f64) -> Vec<(f64, f64)> {
    let mut stretches = Vec::new();
    let mut s = s_lo;
    let mut parking = rng.random_bool(0.5);
    while s < s_hi {
        let length = if parking {
            rng.random_range(30.0..100.0)
        } else {
            rng.random_range(30.0..120.0)
        };
        if parking {
            stretches.push((s, s + length));
        }
        s += length;
        parking = !parking;
    }
    stretches
}

fn in_stretches(stretches: &[(f64, f64)], s: f64) -> bool {
    stretches.iter().any(|&(a, b)| s >= a && s < b)
}

/// Ground triangles over `s_lo..s_hi` and the full mesh width, labelled per triangle.
fn ground(placer: &mut Placer<'_>, s_lo: f64, s_hi: f64, parking: [&[(f64, f64)]; 2]) {
    let columns = Street::ground_columns();
    let rows = ((s_hi - s_lo) / GROUND_ROW).ceil().max(1.0) as usize + 1;
    let mut previous: Vec<Vector> = columns.iter().map(|&d| placer.ground(s_lo, d)).collect();
    for row in 1..rows {
        let s0 = s_lo + (row - 1) as f64 * GROUND_ROW;
        let s1 = s_lo + row as f64 * GROUND_ROW;
        let current: Vec<Vector> = columns.iter().map(|&d| placer.ground(s1, d)).collect();
        let s_mid = 0.5 * (s0 + s1);
        for j in 0..columns.len() - 1 {
            let d_mid = 0.5 * (columns[j] + columns[j + 1]);
            let side = usize::from(d_mid > 0.0);
            let kind = Street::ground_kind(d_mid, in_stretches(parking[side], s_mid));
            let surface = match kind {
                GroundKind::Road => Surface::new(semantic::ROAD, 0, 0.36),
                GroundKind::Parking => Surface::new(semantic::PARKING, 0, 0.38),
                GroundKind::Sidewalk => Surface::new(semantic::SIDEWALK, 0, 0.42),
                GroundKind::Terrain => Surface::new(semantic::TERRAIN, 0, 0.45),
            };
            let (a, b, c, e) = (previous[j], previous[j + 1], current[j], current[j + 1]);
            placer.parts.push(Part::new(
                Primitive::Triangle(Triangle::new(a, c, e)),
                surface,
            ));
            placer.parts.push(Part::new(
                Primitive::Triangle(Triangle::new(a, e, b)),
                surface,
            ));
            placer.mark(s_mid);
        }
        previous = current;
    }
}

/// One side's building line: façades with setbacks, upper-storey recesses and balconies, front
/// yards with hedges or fences, and gaps with trees, bushes and second-row buildings.
fn buildings(placer: &mut Placer<'_>, rng: &mut ChaCha8Rng, side: f64, s_lo: f64, s_hi: f64) {
    let mut s = s_lo - 15.0;
    while s < s_hi + 15.0 {
        if rng.random_bool(0.3) {
            let gap = rng.random_range(4.0..14.0);
            gap_fill(placer, rng, side, s, s + gap);
            s += gap;
        }
        let width = rng.random_range(8.0..26.0);
        let setback = if rng.random_bool(0.4) {
            0.0
        } else {
            rng.random_range(0.5..5.0)
        };
        let depth = rng.random_range(8.0..16.0);
        let height: f32 = rng.random_range(5.0..19.0);
        let s_mid = s + 0.5 * width;
        let front = SIDEWALK_OUTER + setback;
        let corners = [
            placer.ground(s, side * front).z,
            placer.ground(s + width, side * front).z,
        ];
        let bottom = corners[0].min(corners[1]) - 0.8;
        let wall = Surface::new(semantic::BUILDING, 0, rng.random_range(0.3..0.6));
        if rng.random_bool(0.35) && height > 8.0 {
            // Upper storeys set back from the ground-floor façade.
            let lower: f32 = rng.random_range(3.5..6.0);
            let recess = rng.random_range(1.5..3.0);
            let ground_level = corners[0].max(corners[1]);
            placer.street_box(
                (s_mid, side * (front + 0.5 * depth)),
                (width, depth),
                bottom,
                ground_level - bottom + lower,
                wall,
            );
            placer.street_box(
                (s_mid, side * (front + recess + 0.5 * (depth - recess))),
                (width, depth - recess),
                bottom,
                ground_level - bottom + height,
                wall,
            );
        } else {
            placer.street_box(
                (s_mid, side * (front + 0.5 * depth)),
                (width, depth),
                bottom,
                height + 0.8,
                wall,
            );
        }
        if rng.random_bool(0.3) && height > 7.0 {
            let ground_level = corners[0].max(corners[1]);
            let mut floor = 3.2;
            while floor < height - 1.5 {
                placer.street_box(
                    (s_mid, side * (front - 0.5)),
                    (0.6 * width, 1.0),
                    ground_level + floor,
                    0.15,
                    wall,
                );
                floor += 3.0;
            }
        }
        if setback >= 1.2 {
            let yard_front = side * (SIDEWALK_OUTER + 0.35);
            let base = placer.ground(s_mid, yard_front).z;
            if rng.random_bool(0.65) {
                let hedge = Surface::new(semantic::VEGETATION, 0, rng.random_range(0.35..0.5));
                placer.street_box(
                    (s_mid, yard_front),
                    (width - 0.5, 0.7),
                    base - 0.3,
                    rng.random_range(1.0..1.5),
                    hedge,
                );
            } else {
                let fence = Surface::new(semantic::FENCE, 0, rng.random_range(0.35..0.5));
                placer.street_box(
                    (s_mid, yard_front),
                    (width - 0.5, 0.06),
                    base - 0.3,
                    rng.random_range(1.2..2.0),
                    fence,
                );
            }
        }
        s += width + rng.random_range(0.0..1.0);
    }
}

fn gap_fill(placer: &mut Placer<'_>, rng: &mut ChaCha8Rng, side: f64, s0: f64, s1: f64) {
    if rng.random_bool(0.5) {
        let base = placer
            .ground(0.5 * (s0 + s1), side * (SIDEWALK_OUTER + 0.1))
            .z;
        let fence = Surface::new(semantic::FENCE, 0, rng.random_range(0.35..0.5));
        placer.street_box(
            (0.5 * (s0 + s1), side * (SIDEWALK_OUTER + 0.1)),
            (s1 - s0, 0.05),
            base - 0.3,
            1.9,
            fence,
        );
    }
    for _ in 0..rng.random_range(1..4) {
        let s = rng.random_range(s0..s1);
        let d = side * rng.random_range(SIDEWALK_OUTER + 2.0..26.0);
        if rng.random_bool(0.6) {
            placer.tree(rng, s, d);
        } else {
            placer.bush(rng, s, d);
        }
    }
    if rng.random_bool(0.6) {
        let depth = rng.random_range(8.0..14.0);
        let d = side * rng.random_range(26.0..36.0);
        let base = placer.ground(0.5 * (s0 + s1), d).z;
        let wall = Surface::new(semantic::BUILDING, 0, rng.random_range(0.2..0.5));
        placer.street_box(
            (0.5 * (s0 + s1), d),
            ((s1 - s0) + 12.0, depth),
            base - 0.8,
            rng.random_range(8.0..22.0),
            wall,
        );
    }
}

/// Street furniture on one sidewalk: lamp posts, traffic signs, tree rows, cones, standing people.
fn furniture(placer: &mut Placer<'_>, rng: &mut ChaCha8Rng, side: f64, s_lo: f64, s_hi: f64) {
    let pole = Surface::new(semantic::POLE, 0, 0.45);
    let mut s = s_lo + rng.random_range(0.0..30.0);
    while s < s_hi {
        let d = side * 6.45;
        let height = rng.random_range(6.0..8.5);
        placer.vertical_capsule(s, d, height, 0.1, pole);
        let top = placer.ground(s, d).z + height - 0.15;
        placer.street_box((s, side * 5.55), (0.1, 1.8), top - 0.05, 0.1, pole);
        s += rng.random_range(25.0..40.0);
    }
    let mut s = s_lo + rng.random_range(0.0..60.0);
    while s < s_hi {
        let d = side * 6.3;
        placer.vertical_capsule(s, d, 2.7, 0.035, pole);
        let base = placer.ground(s, d).z;
        let sign = Surface::new(semantic::TRAFFIC_SIGN, 0, rng.random_range(0.75..0.95));
        placer.street_box((s, d), (0.03, 0.64), base + 2.0, 0.64, sign);
        s += rng.random_range(35.0..90.0);
    }
    let mut s = s_lo;
    let mut trees = rng.random_bool(0.7);
    while s < s_hi {
        let stretch = rng.random_range(40.0..120.0);
        if trees {
            let mut t = s + rng.random_range(0.0..6.0);
            while t < s + stretch {
                let d = side * rng.random_range(7.6..8.2);
                placer.tree(rng, t, d);
                t += rng.random_range(7.0..13.0);
            }
        }
        s += stretch;
        trees = !trees;
    }
    let mut s = s_lo + rng.random_range(20.0..150.0);
    while s < s_hi {
        let cone = Surface::new(semantic::OTHER_OBJECT, 0, rng.random_range(0.6..0.8));
        for k in 0..rng.random_range(3..6) {
            let base = placer.ground(s + 1.5 * k as f64, side * (ROAD_HALF_WIDTH - 0.4));
            placer.parts.push(Part::new(
                Primitive::upright_cone(base - Vector::new(0.0, 0.0, 0.02), 0.72, 0.17),
                cone,
            ));
        }
        placer.mark(s);
        s += rng.random_range(120.0..260.0);
    }
    let mut s = s_lo + rng.random_range(30.0..200.0);
    while s < s_hi {
        let instance = placer.instance();
        let base = placer.ground(s, side * rng.random_range(7.0..9.0));
        let person = Surface::new(semantic::PERSON, instance, rng.random_range(0.15..0.45));
        person_parts(base, rng.random_range(1.55..1.9), person, &mut placer.parts);
        placer.mark(s);
        s += rng.random_range(80.0..220.0);
    }
}

/// Parked cars along the parking strips of one side, nose in the direction of that side's traffic.
fn parked_cars(placer: &mut Placer<'_>, rng: &mut ChaCha8Rng, side: f64, stretches: &[(f64, f64)]) {
    let d = side * (0.5 * (PARKING_INNER + ROAD_HALF_WIDTH) - 0.05);
    for &(start, end) in stretches {
        let mut s = start + rng.random_range(0.5..4.0);
        loop {
            let shape = CarShape::random(rng);
            let length = f64::from(shape.length);
            if s + length > end {
                break;
            }
            if rng.random_bool(0.65) {
                let s_mid = s + 0.5 * length;
                let base = placer.ground(s_mid, d);
                let heading = placer.heading(s_mid)
                    + if side > 0.0 {
                        std::f32::consts::PI
                    } else {
                        0.0
                    };
                let yaw = heading + rng.random_range(-0.04..0.04);
                let instance = placer.instance();
                shape.parts(base, yaw, semantic::CAR, instance, &mut placer.parts);
                placer.mark(s_mid);
            }
            s += length + rng.random_range(0.8..3.5);
        }
    }
}

/// Generates the scene for a drive over ego arc lengths `s_first..s_last` lasting `duration_secs`.
/// Static objects cover 130 m beyond both ends (more than the sensor's range).
///
/// A randomised drive (`domain`) roughens the terrain and adds clutter and shrubs on both sides;
/// everything else is drawn from the same streams as without it.
pub fn generate(
    seed: u64,
    s_first: f64,
    s_last: f64,
    duration_secs: f64,
    domain: Option<&Domain>,
) -> Scene {
    let margin = 130.0;
    let (s_lo, s_hi) = (s_first - margin, s_last + margin);
    let mut street = Street::generate(&mut stream(seed, 1), s_lo - 20.0, s_hi + 20.0);
    if let Some(domain) = domain {
        street.roughen_terrain(domain.terrain_roughness);
    }
    let mut placer = Placer {
        street: &street,
        parts: Vec::new(),
        part_s: Vec::new(),
        next_instance: 1,
    };
    let mut layout = stream(seed, 2);
    let parking = [
        parking_stretches(&mut layout, s_lo, s_hi),
        parking_stretches(&mut layout, s_lo, s_hi),
    ];
    ground(&mut placer, s_lo, s_hi, [&parking[0], &parking[1]]);
    for (k, side) in [-1.0, 1.0].into_iter().enumerate() {
        let tag = 10 * (k as u64 + 1);
        buildings(&mut placer, &mut stream(seed, tag + 1), side, s_lo, s_hi);
        furniture(&mut placer, &mut stream(seed, tag + 2), side, s_lo, s_hi);
        parked_cars(&mut placer, &mut stream(seed, tag + 3), side, &parking[k]);
        if let Some(domain) = domain {
            let rng = &mut stream(seed, tag + 4);
            clutter::place(&mut placer, rng, side, (s_lo, s_hi), domain);
        }
    }
    let first_moving = placer.next_instance;
    // Every placement marks its parts; this only guards against a placement that forgot to.
    placer.mark(s_hi);
    let tagged = std::mem::take(&mut placer.part_s)
        .into_iter()
        .zip(std::mem::take(&mut placer.parts));
    let (ground, objects): (Vec<TaggedPart>, Vec<TaggedPart>) =
        tagged.partition(|(_, part)| matches!(part.primitive, Primitive::Triangle(_)));
    let actors = actors::generate(
        &mut stream(seed, 3),
        s_lo,
        s_hi,
        duration_secs,
        first_moving,
    );
    Scene {
        ground: PartsAlong::new(ground),
        objects: PartsAlong::new(objects),
        street,
        actors,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_has_every_static_class_and_is_deterministic() {
        let a = generate(7, 0.0, 50.0, 5.0, None);
        let b = generate(7, 0.0, 50.0, 5.0, None);
        let c = generate(8, 0.0, 50.0, 5.0, None);
        assert_eq!(a.objects.len(), b.objects.len());
        assert_ne!(a.objects.len(), c.objects.len());
        let labels: std::collections::BTreeSet<u16> = a
            .ground
            .parts()
            .iter()
            .chain(a.objects.parts())
            .map(|p| p.surface.label)
            .collect();
        for label in [
            semantic::ROAD,
            semantic::SIDEWALK,
            semantic::BUILDING,
            semantic::CAR,
            semantic::VEGETATION,
            semantic::TRUNK,
            semantic::TERRAIN,
            semantic::POLE,
            semantic::TRAFFIC_SIGN,
        ] {
            assert!(labels.contains(&label), "missing label {label}");
        }
        assert!(stream_seed(1, 2) != stream_seed(2, 1));
    }
}
