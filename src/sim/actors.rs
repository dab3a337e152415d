//! Cars and pedestrians: the parked ones are static parts of the scene, the moving ones are
//! re-placed at every scan's timestamp and carry SemanticKITTI's *moving* labels, so that a map
//! builder's moving-object removal has something to remove.

use parry3d::math::Vector;
use parry3d::shape::{Ball, Capsule};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::semantic;
use super::street::{LANE_OFFSET, SIDEWALK_OUTER, Street};
use super::world::{Part, PartSet, Primitive, Surface};

/// Outer dimensions of a car, metres.
#[derive(Debug, Clone, Copy)]
pub struct CarShape {
    pub length: f32,
    pub width: f32,
    pub height: f32,
    pub albedo: f32,
}

impl CarShape {
    /// A passenger car of 3.8-4.8 m with a random paint reflectivity.
    pub fn random(rng: &mut ChaCha8Rng) -> Self {
        Self {
            length: rng.random_range(3.8..4.8),
            width: rng.random_range(1.68..1.9),
            height: rng.random_range(1.4..1.6),
            albedo: rng.random_range(0.2..0.65),
        }
    }

    /// Body, cabin and four wheels: six boxes standing on `ground` with the nose towards `yaw`.
    pub fn parts(&self, ground: Vector, yaw: f32, label: u16, instance: u16, out: &mut Vec<Part>) {
        let (cos, sin) = (yaw.cos(), yaw.sin());
        let place =
            |x: f32, y: f32, z: f32| ground + Vector::new(x * cos - y * sin, x * sin + y * cos, z);
        let paint = Surface::new(label, instance, self.albedo);
        let body_bottom = 0.3;
        let body_top = 0.62 * self.height + 0.1;
        out.push(Part::new(
            Primitive::oriented_box(
                place(0.0, 0.0, 0.5 * (body_bottom + body_top)),
                Vector::new(
                    0.5 * self.length,
                    0.5 * self.width,
                    0.5 * (body_top - body_bottom),
                ),
                yaw,
            ),
            paint,
        ));
        // Glass reflects little of the laser back.
        let glass = Surface::new(label, instance, 0.12);
        out.push(Part::new(
            Primitive::oriented_box(
                place(-0.08 * self.length, 0.0, 0.5 * (body_top + self.height)),
                Vector::new(
                    0.27 * self.length,
                    0.5 * self.width - 0.08,
                    0.5 * (self.height - body_top),
                ),
                yaw,
            ),
            glass,
        ));
        let rubber = Surface::new(label, instance, 0.08);
        for (x, y) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
            out.push(Part::new(
                Primitive::oriented_box(
                    place(x * 0.33 * self.length, y * (0.5 * self.width - 0.13), 0.32),
                    Vector::new(0.32, 0.11, 0.32),
                    yaw,
                ),
                rubber,
            ));
        }
    }
}

/// A person as a capsule (legs and torso) and a ball (head), standing on `ground`.
pub fn person_parts(ground: Vector, height: f32, surface: Surface, out: &mut Vec<Part>) {
    let radius = 0.21;
    let head = 0.11;
    out.push(Part::new(
        Primitive::Capsule(Capsule::new(
            ground + Vector::new(0.0, 0.0, radius),
            ground + Vector::new(0.0, 0.0, height - 2.0 * head - radius - 0.02),
            radius,
        )),
        surface,
    ));
    out.push(Part::new(
        Primitive::Ball {
            shape: Ball::new(head),
            center: ground + Vector::new(0.0, 0.0, height - head),
        },
        surface,
    ));
}

/// What a moving actor looks like.
#[derive(Debug, Clone, Copy)]
pub enum Body {
    Car(CarShape),
    Person { height: f32, albedo: f32 },
}

/// How a moving actor moves, in street coordinates.
#[derive(Debug, Clone, Copy)]
pub enum Motion {
    /// Constant speed along the street (negative: against increasing `s`) at offset `d`.
    Along { s0: f64, d: f64, speed: f64 },
    /// A car ahead of the ego vehicle in its lane, at a gap that breathes slowly.
    Lead {
        d: f64,
        gap_mean: f64,
        gap_amplitude: f64,
        gap_period_secs: f64,
        phase: f64,
    },
}

/// A moving car (label 252) or walking person (254).
#[derive(Debug, Clone, Copy)]
pub struct Actor {
    pub body: Body,
    pub motion: Motion,
    pub instance: u16,
}

impl Actor {
    /// Street coordinates and travel direction (+1 along `s`, -1 against) at `time_secs`, given
    /// the ego vehicle's arc length then.
    pub fn placement(&self, time_secs: f64, ego_s: f64) -> (f64, f64, f64) {
        match self.motion {
            Motion::Along { s0, d, speed } => (s0 + speed * time_secs, d, speed.signum()),
            Motion::Lead {
                d,
                gap_mean,
                gap_amplitude,
                gap_period_secs,
                phase,
            } => {
                let w = std::f64::consts::TAU / gap_period_secs;
                (
                    ego_s + gap_mean + gap_amplitude * (w * time_secs + phase).sin(),
                    d,
                    1.0,
                )
            }
        }
    }

    /// Appends this actor's parts at `time_secs`.
    pub fn parts_at(&self, street: &Street, time_secs: f64, ego_s: f64, out: &mut Vec<Part>) {
        let (s, d, direction) = self.placement(time_secs, ego_s);
        let frame = street.frame_at(s);
        let (x, y) = frame.offset(d);
        let ground = Vector::new(x as f32, y as f32, street.surface_height(s, d) as f32);
        let yaw = if direction >= 0.0 {
            frame.heading
        } else {
            frame.heading + std::f64::consts::PI
        };
        match self.body {
            Body::Car(shape) => {
                shape.parts(ground, yaw as f32, semantic::MOVING_CAR, self.instance, out)
            }
            Body::Person { height, albedo } => person_parts(
                ground,
                height,
                Surface::new(semantic::MOVING_PERSON, self.instance, albedo),
                out,
            ),
        }
    }
}

/// The moving actors of a drive lasting `duration_secs` over arc lengths `s_lo..s_hi`: a stream
/// of oncoming cars in the other lane, maybe a car leading the ego vehicle, and pedestrians on
/// both sidewalks. Instance ids start at `first_instance`.
pub fn generate(
    rng: &mut ChaCha8Rng,
    s_lo: f64,
    s_hi: f64,
    duration_secs: f64,
    first_instance: u16,
) -> Vec<Actor> {
    let mut actors = Vec::new();
    let mut instance = first_instance;
    let mut next_instance = || {
        let id = instance;
        instance = if instance == u16::MAX {
            1
        } else {
            instance + 1
        };
        id
    };
    // Oncoming traffic flows at one speed, so cars in the same lane never drive through each other.
    let oncoming_speed = rng.random_range(7.0..12.0);
    let mut s = s_lo + rng.random_range(0.0..20.0);
    let s_end = s_hi + oncoming_speed * duration_secs;
    while s < s_end {
        actors.push(Actor {
            body: Body::Car(CarShape::random(rng)),
            motion: Motion::Along {
                s0: s,
                d: LANE_OFFSET,
                speed: -oncoming_speed,
            },
            instance: next_instance(),
        });
        s += rng.random_range(22.0..70.0);
    }
    if rng.random_bool(0.75) {
        actors.push(Actor {
            body: Body::Car(CarShape::random(rng)),
            motion: Motion::Lead {
                d: -LANE_OFFSET,
                gap_mean: rng.random_range(18.0..30.0),
                gap_amplitude: rng.random_range(3.0..8.0),
                gap_period_secs: rng.random_range(8.0..20.0),
                phase: rng.random_range(0.0..std::f64::consts::TAU),
            },
            instance: next_instance(),
        });
    }
    for side in [-1.0, 1.0] {
        let walk_margin = 1.6 * duration_secs;
        let mut s = s_lo - walk_margin + rng.random_range(0.0..15.0);
        while s < s_hi + walk_margin {
            let speed = rng.random_range(1.0..1.6) * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            actors.push(Actor {
                body: Body::Person {
                    height: rng.random_range(1.55..1.9),
                    albedo: rng.random_range(0.25..0.5),
                },
                motion: Motion::Along {
                    s0: s,
                    d: side * rng.random_range(6.9..SIDEWALK_OUTER - 0.6),
                    speed,
                },
                instance: next_instance(),
            });
            s += rng.random_range(12.0..45.0);
        }
    }
    actors
}

/// The parts of every actor within `radius` of `center` (x, y) at `time_secs`, behind their own
/// small hierarchy (rebuilt per scan: a few dozen leaves).
pub fn moving_parts(
    actors: &[Actor],
    street: &Street,
    time_secs: f64,
    ego_s: f64,
    center: (f64, f64),
    radius: f64,
) -> PartSet {
    let mut parts = Vec::new();
    for actor in actors {
        let (s, d, _) = actor.placement(time_secs, ego_s);
        let (lo, hi) = street.s_range();
        if s < lo || s > hi {
            continue;
        }
        let (x, y) = street.to_world(s, d);
        if (x - center.0).powi(2) + (y - center.1).powi(2) <= radius * radius {
            actor.parts_at(street, time_secs, ego_s, &mut parts);
        }
    }
    PartSet::new(parts)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn actors_move_between_scans_and_carry_moving_labels() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let street = Street::generate(&mut rng, -200.0, 400.0);
        let actors = generate(&mut rng, -150.0, 300.0, 10.0, 100);
        assert!(actors.iter().any(|a| matches!(a.body, Body::Car(_))));
        assert!(actors.iter().any(|a| matches!(a.body, Body::Person { .. })));
        let mut ids: Vec<u16> = actors.iter().map(|a| a.instance).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), actors.len());
        for actor in &actors {
            let (s0, _, _) = actor.placement(0.0, 0.0);
            let (s1, _, _) = actor.placement(0.1, 0.9);
            assert!((s1 - s0).abs() > 0.05, "actor does not move: {actor:?}");
        }
        let set = moving_parts(&actors, &street, 0.0, 0.0, (0.0, 0.0), 120.0);
        assert!(!set.is_empty());
        assert!(set.parts().iter().all(|p| {
            p.surface.label == semantic::MOVING_CAR || p.surface.label == semantic::MOVING_PERSON
        }));
    }
}
