//! The street every simulated object is placed along: a centre line of straight and curved
//! segments parameterised by arc length `s`, and the ground surface around it.
//!
//! Objects live in *street coordinates* `(s, d)`: `s` metres along the centre line and `d` metres
//! to its left. Working in street coordinates keeps the scene generator free of trigonometry:
//! "a parked car 4.9 m to the right at s = 120" is placed the same way on a straight and on a curve.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Half width of the carriageway (two lanes plus a parking strip on each side), metres.
pub const ROAD_HALF_WIDTH: f64 = 6.0;
/// Inner edge of the parking strip, metres from the centre line.
pub const PARKING_INNER: f64 = 3.8;
/// Height of the kerb between road and sidewalk, metres.
pub const CURB_HEIGHT: f64 = 0.12;
/// Width of the kerb's vertical face in the ground mesh (the step between two vertex columns).
pub const CURB_STEP: f64 = 0.02;
/// Outer edge of the sidewalk (where building lots and terrain begin), metres.
pub const SIDEWALK_OUTER: f64 = 9.5;
/// Lateral offset of the centre of a driving lane (right-hand traffic: ego at `-LANE_OFFSET`).
pub const LANE_OFFSET: f64 = 1.8;
/// How far the ground mesh extends to each side of the centre line, metres. Smaller than the
/// smallest curve radius so that the mesh never folds over itself on the inside of a curve.
pub const GROUND_HALF_WIDTH: f64 = 45.0;
/// Smallest radius of a curved segment, metres.
const MIN_CURVE_RADIUS: f64 = 60.0;
/// The street's heading stays within this many radians of its initial heading, so that the street
/// never comes back near itself and the ground mesh of two stretches never overlaps.
const MAX_HEADING: f64 = 0.7;

/// What the ground is at a lateral offset (and so which label and material its triangles get).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GroundKind {
    Road,
    Parking,
    Sidewalk,
    Terrain,
}

/// One piece of the centre line.
#[derive(Debug, Clone, Copy)]
struct Segment {
    /// Arc length at the start of the segment.
    s0: f64,
    length: f64,
    x0: f64,
    y0: f64,
    heading0: f64,
    /// Signed curvature (1/radius, positive turns left); zero for a straight.
    curvature: f64,
}

impl Segment {
    fn at(&self, s: f64) -> (f64, f64, f64) {
        let u = s - self.s0;
        if self.curvature.abs() < 1e-9 {
            (
                self.x0 + u * self.heading0.cos(),
                self.y0 + u * self.heading0.sin(),
                self.heading0,
            )
        } else {
            let k = self.curvature;
            let heading = self.heading0 + k * u;
            (
                self.x0 + (heading.sin() - self.heading0.sin()) / k,
                self.y0 - (heading.cos() - self.heading0.cos()) / k,
                heading,
            )
        }
    }
}

/// A point of the centre line with its tangent direction.
#[derive(Debug, Clone, Copy)]
pub struct StreetFrame {
    pub x: f64,
    pub y: f64,
    /// Tangent direction, radians counter-clockwise from the world x axis.
    pub heading: f64,
}

impl StreetFrame {
    /// The world position `d` metres to the left of this centre-line point.
    pub fn offset(&self, d: f64) -> (f64, f64) {
        (
            self.x - d * self.heading.sin(),
            self.y + d * self.heading.cos(),
        )
    }
}

/// One sinusoidal undulation of the ground, `amplitude · sin(kx·x + ky·y + phase)`.
#[derive(Debug, Clone, Copy)]
struct Wave {
    amplitude: f64,
    kx: f64,
    ky: f64,
    phase: f64,
}

impl Wave {
    fn random(rng: &mut ChaCha8Rng, amplitude: f64, wavelength: f64) -> Self {
        let direction = rng.random_range(0.0..std::f64::consts::TAU);
        let k = std::f64::consts::TAU / wavelength;
        Self {
            amplitude,
            kx: k * direction.cos(),
            ky: k * direction.sin(),
            phase: rng.random_range(0.0..std::f64::consts::TAU),
        }
    }

    fn at(&self, x: f64, y: f64) -> f64 {
        self.amplitude * (self.kx * x + self.ky * y + self.phase).sin()
    }
}

/// The centre line and the ground height function around it.
#[derive(Debug, Clone)]
pub struct Street {
    segments: Vec<Segment>,
    /// Ground slope along world x and y (a gentle grade, about 1 %).
    grade: (f64, f64),
    /// Large, smooth undulations shared by road and terrain.
    waves: Vec<Wave>,
    /// Extra short-wavelength bumps of the terrain beyond the sidewalks.
    terrain_waves: Vec<Wave>,
}

impl Street {
    /// A street covering arc lengths `s_min..s_max`, starting at the world origin heading along +x
    /// at `s = 0`, with straight stretches of 60-180 m joined by curves of 15-35°.
    pub fn generate(rng: &mut ChaCha8Rng, s_min: f64, s_max: f64) -> Self {
        let mut segments = Vec::new();
        // The first segment is straight and runs through s = 0 at the origin.
        let first_length = rng.random_range(60.0..140.0) - s_min.min(0.0);
        let mut current = Segment {
            s0: s_min.min(0.0),
            length: first_length,
            x0: s_min.min(0.0),
            y0: 0.0,
            heading0: 0.0,
            curvature: 0.0,
        };
        loop {
            segments.push(current);
            let end_s = current.s0 + current.length;
            if end_s >= s_max {
                break;
            }
            let (x, y, heading) = current.at(end_s);
            current = if current.curvature == 0.0 {
                // A curve: turn towards the side that keeps the heading within ±MAX_HEADING.
                let angle = rng.random_range(0.26..0.61);
                let left = if heading + angle > MAX_HEADING {
                    false
                } else if heading - angle < -MAX_HEADING {
                    true
                } else {
                    rng.random_bool(0.5)
                };
                let radius = rng.random_range(MIN_CURVE_RADIUS..150.0);
                let sign = if left { 1.0 } else { -1.0 };
                Segment {
                    s0: end_s,
                    length: angle * radius,
                    x0: x,
                    y0: y,
                    heading0: heading,
                    curvature: sign / radius,
                }
            } else {
                Segment {
                    s0: end_s,
                    length: rng.random_range(60.0..180.0),
                    x0: x,
                    y0: y,
                    heading0: heading,
                    curvature: 0.0,
                }
            };
        }
        let grade_direction = rng.random_range(0.0..std::f64::consts::TAU);
        let grade = rng.random_range(0.004..0.015);
        let waves = vec![
            Wave::random(rng, 0.5, 160.0),
            Wave::random(rng, 0.15, 45.0),
            Wave::random(rng, 0.035, 9.0),
            Wave::random(rng, 0.012, 3.3),
        ];
        let terrain_waves = vec![Wave::random(rng, 0.12, 7.0), Wave::random(rng, 0.05, 2.3)];
        Self {
            segments,
            grade: (grade * grade_direction.cos(), grade * grade_direction.sin()),
            waves,
            terrain_waves,
        }
    }

    /// Scales the terrain's short bumps (domain randomisation: rough verges and lots).
    pub fn roughen_terrain(&mut self, factor: f64) {
        for wave in &mut self.terrain_waves {
            wave.amplitude *= factor;
        }
    }

    /// Arc length covered by the centre line.
    pub fn s_range(&self) -> (f64, f64) {
        match (self.segments.first(), self.segments.last()) {
            (Some(first), Some(last)) => (first.s0, last.s0 + last.length),
            _ => (0.0, 0.0),
        }
    }

    /// The centre-line point at arc length `s` (extrapolated straight beyond the ends).
    pub fn frame_at(&self, s: f64) -> StreetFrame {
        let index = self
            .segments
            .partition_point(|segment| segment.s0 <= s)
            .saturating_sub(1);
        let (x, y, heading) = self.segments[index.min(self.segments.len() - 1)].at(s);
        StreetFrame { x, y, heading }
    }

    /// The world position of street coordinates `(s, d)`.
    pub fn to_world(&self, s: f64, d: f64) -> (f64, f64) {
        self.frame_at(s).offset(d)
    }

    /// Ground height shared by everything: grade plus smooth undulations.
    fn base_height(&self, x: f64, y: f64) -> f64 {
        self.grade.0 * x + self.grade.1 * y + self.waves.iter().map(|w| w.at(x, y)).sum::<f64>()
    }

    /// Which ground a lateral offset is on. `parking` says whether this stretch has a parking strip.
    pub fn ground_kind(d: f64, parking: bool) -> GroundKind {
        let a = d.abs();
        if a < PARKING_INNER {
            GroundKind::Road
        } else if a < ROAD_HALF_WIDTH {
            if parking {
                GroundKind::Parking
            } else {
                GroundKind::Road
            }
        } else if a < SIDEWALK_OUTER {
            GroundKind::Sidewalk
        } else {
            GroundKind::Terrain
        }
    }

    /// Height of the cross-section at lateral offset `d` relative to the base height: a cambered
    /// road, the kerb step (over `CURB_STEP`), a sidewalk sloping towards the road, then terrain.
    fn profile(d: f64) -> f64 {
        let a = d.abs();
        let road_edge = -0.015 * ROAD_HALF_WIDTH;
        if a <= ROAD_HALF_WIDTH {
            -0.015 * a
        } else if a < ROAD_HALF_WIDTH + CURB_STEP {
            road_edge + CURB_HEIGHT * (a - ROAD_HALF_WIDTH) / CURB_STEP
        } else if a <= SIDEWALK_OUTER {
            road_edge + CURB_HEIGHT + 0.01 * (a - ROAD_HALF_WIDTH - CURB_STEP)
        } else {
            road_edge + CURB_HEIGHT + 0.01 * (SIDEWALK_OUTER - ROAD_HALF_WIDTH - CURB_STEP)
        }
    }

    /// Ground height at street coordinates `(s, d)`.
    pub fn surface_height(&self, s: f64, d: f64) -> f64 {
        let (x, y) = self.to_world(s, d);
        let mut z = self.base_height(x, y) + Self::profile(d);
        let a = d.abs();
        if a > SIDEWALK_OUTER {
            // Terrain bumps fade in over two metres beyond the sidewalk so that the edge is continuous.
            let fade = ((a - SIDEWALK_OUTER) / 2.0).min(1.0);
            z += fade * self.terrain_waves.iter().map(|w| w.at(x, y)).sum::<f64>();
        }
        z
    }

    /// Lateral offsets of the ground mesh's vertex columns, from `-GROUND_HALF_WIDTH` to
    /// `+GROUND_HALF_WIDTH`: 1 m on the road and sidewalk, a column pair at each kerb, 2.5 m beyond.
    pub fn ground_columns() -> Vec<f64> {
        let mut right = Vec::new();
        let mut d: f64 = 0.0;
        while d < ROAD_HALF_WIDTH - 1e-9 {
            right.push(d);
            d += 1.0;
        }
        right.push(ROAD_HALF_WIDTH);
        right.push(ROAD_HALF_WIDTH + CURB_STEP);
        d = 7.0;
        while d < SIDEWALK_OUTER - 1e-9 {
            right.push(d);
            d += 1.0;
        }
        right.push(SIDEWALK_OUTER);
        d = SIDEWALK_OUTER + 2.5;
        while d < GROUND_HALF_WIDTH - 1e-9 {
            right.push(d);
            d += 2.5;
        }
        right.push(GROUND_HALF_WIDTH);
        let mut columns: Vec<f64> = right.iter().skip(1).rev().map(|d| -d).collect();
        columns.extend(right);
        columns
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn centre_line_is_continuous_and_arc_length_parameterised() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let street = Street::generate(&mut rng, -150.0, 2000.0);
        let (s_min, s_max) = street.s_range();
        assert!(s_min <= -150.0 && s_max >= 2000.0);
        let origin = street.frame_at(0.0);
        assert!(origin.x.abs() < 1e-9 && origin.y.abs() < 1e-9 && origin.heading.abs() < 1e-12);
        let step = 0.25;
        let mut s = s_min;
        let mut previous = street.frame_at(s);
        while s + step < s_max {
            s += step;
            let next = street.frame_at(s);
            let distance = ((next.x - previous.x).powi(2) + (next.y - previous.y).powi(2)).sqrt();
            assert!((distance - step).abs() < 1e-3, "s {s}: step {distance}");
            assert!(next.heading.abs() <= MAX_HEADING + 1e-9);
            previous = next;
        }
    }

    #[test]
    fn kerb_is_a_step_and_columns_are_sorted() {
        let columns = Street::ground_columns();
        assert!(columns.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(columns.first().copied(), Some(-GROUND_HALF_WIDTH));
        assert_eq!(columns.last().copied(), Some(GROUND_HALF_WIDTH));
        let step = Street::profile(ROAD_HALF_WIDTH + CURB_STEP) - Street::profile(ROAD_HALF_WIDTH);
        assert!((step - CURB_HEIGHT).abs() < 1e-12);
        assert_eq!(Street::ground_kind(-1.0, true), GroundKind::Road);
        assert_eq!(Street::ground_kind(-5.0, true), GroundKind::Parking);
        assert_eq!(Street::ground_kind(7.0, false), GroundKind::Sidewalk);
        assert_eq!(Street::ground_kind(20.0, false), GroundKind::Terrain);
    }
}
