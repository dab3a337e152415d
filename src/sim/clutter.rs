//! The clutter and shrubs of a randomised drive ([`super::domain`]): the small, irregular
//! things real streets are full of and the plain simulator leaves out. Bins, crates, bollard
//! rows, parked bicycles and low walls stand on the sidewalk and the verge; shrubs are clumps of
//! overlapping balls on the terrain and in the lots.

use parry3d::math::Vector;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::domain::Domain;
use super::scene::Placer;
use super::semantic;
use super::world::Surface;

/// The clutter and the shrubs of a randomised `domain` along one side (`side` = ±1) of the
/// street stretch `s_lo..s_hi`.
pub(super) fn place(
    placer: &mut Placer<'_>,
    rng: &mut ChaCha8Rng,
    side: f64,
    stretch: (f64, f64),
    domain: &Domain,
) {
    along(rng, stretch, domain.clutter_per_100m, |rng, s| {
        clutter(placer, rng, side, s)
    });
    along(rng, stretch, domain.shrubs_per_100m, |rng, s| {
        shrub(placer, rng, side, s)
    });
}

/// Calls `place` at arc lengths in `s_lo..s_hi` about `per_100m` per 100 m apart (each gap
/// 0.3-1.7 × the mean), its draws interleaved with the gaps' on the one stream.
fn along(
    rng: &mut ChaCha8Rng,
    (s_lo, s_hi): (f64, f64),
    per_100m: f64,
    mut place: impl FnMut(&mut ChaCha8Rng, f64),
) {
    let mean_gap = 100.0 / per_100m.max(0.1);
    let mut s = s_lo + rng.random_range(0.0..mean_gap);
    while s < s_hi {
        place(rng, s);
        s += rng.random_range(0.3..1.7) * mean_gap;
    }
}

/// One clutter object at arc length `s`.
fn clutter(placer: &mut Placer<'_>, rng: &mut ChaCha8Rng, side: f64, s: f64) {
    let d = side * rng.random_range(6.6..14.0);
    let base = placer.ground(s, d).z;
    match rng.random_range(0..5) {
        0 => {
            let bin = Surface::new(semantic::OTHER_OBJECT, 0, rng.random_range(0.2..0.6));
            let size = rng.random_range(0.5..0.8);
            let height = rng.random_range(0.8..1.2);
            placer.street_box((s, d), (size, size), base - 0.05, height, bin);
        }
        1 => {
            let crate_surface = Surface::new(semantic::OTHER_OBJECT, 0, rng.random_range(0.3..0.8));
            let size = (rng.random_range(0.3..1.6), rng.random_range(0.3..1.6));
            let height = rng.random_range(0.3..1.3);
            placer.street_box((s, d), size, base - 0.05, height, crate_surface);
        }
        2 => {
            let pole = Surface::new(semantic::POLE, 0, rng.random_range(0.4..0.7));
            let edge = side * rng.random_range(6.1..6.5);
            for k in 0..rng.random_range(3..9) {
                placer.vertical_capsule(s + 1.4 * k as f64, edge, 0.95, 0.07, pole);
            }
        }
        3 => {
            let bicycle = Surface::new(semantic::BICYCLE, 0, rng.random_range(0.3..0.6));
            placer.street_box((s, d), (1.7, 0.08), base + 0.05, 0.95, bicycle);
        }
        _ => {
            let wall = Surface::new(semantic::FENCE, 0, rng.random_range(0.3..0.6));
            let length = rng.random_range(3.0..14.0);
            let height = rng.random_range(0.4..1.1);
            placer.street_box(
                (s + 0.5 * length, side * rng.random_range(9.6..16.0)),
                (length, 0.25),
                base - 0.1,
                height,
                wall,
            );
        }
    }
}

/// One shrub clump 9.6-30 m from the centre line at arc length `s`.
fn shrub(placer: &mut Placer<'_>, rng: &mut ChaCha8Rng, side: f64, s: f64) {
    let d = side * rng.random_range(9.6..30.0);
    let base = placer.ground(s, d);
    let leaves = Surface::new(semantic::VEGETATION, 0, rng.random_range(0.4..0.65));
    let spread = rng.random_range(0.5..2.0);
    for _ in 0..rng.random_range(3..8) {
        let radius = rng.random_range(0.25..0.9);
        let offset = Vector::new(
            rng.random_range(-1.0..1.0) * spread,
            rng.random_range(-1.0..1.0) * spread,
            rng.random_range(0.0..0.8) * radius,
        );
        placer.ball(base + offset, radius, leaves);
    }
    placer.mark(s);
}
