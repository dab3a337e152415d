//! Free-space carving: a completed point that lies where the sensor's beams passed through
//! empty space cannot be a surface, so it is removed.
//!
//! A spinning LiDAR measures more than its returns: every beam also shows that the space
//! between the sensor and its return is empty. A point of the completion with a beam just
//! above it and one just below it (in elevation, in the same azimuth column) that both reached
//! farther than the point, by more than a margin, sits in space the scan saw through: it is a
//! hallucination however plausible it looks, e.g. a blob over the road or a smear in front of a
//! wall. Points behind what a beam hit (the occluded part, what completion is for) and points
//! between beams that stopped at them (a surface the scan sampled) are kept. Where one of the
//! two beams is missing (no return, the sky, a dropout) nothing is known, and the point is kept.

use crate::geometry::Point;

/// Azimuth columns of the range image: 0.4°, wider than an HDL-64E's azimuth spacing (0.17°
/// at 10 Hz), so that every beam has a return in most columns.
const AZIMUTH_COLUMNS: usize = 900;

/// Two returns more than this far apart in elevation are not adjacent beams (an HDL-64E's are
/// 0.33-0.5° apart): between them some beams returned nothing, and nothing is known.
const MAX_BEAM_GAP_RADIANS: f32 = 1.2 * std::f32::consts::PI / 180.0;

/// Returns within this much elevation of the one nearest to a point belong to the same beam: a
/// column holds 2-3 returns of each ring, and at a silhouette edge (a pole before a wall) they
/// differ in range. The beam counts as reaching only as far as the nearest of them, so a point
/// that completes the pole is not carved by the wall's return beside it.
const SAME_BEAM_RADIANS: f32 = 0.15 * std::f32::consts::PI / 180.0;

/// The scan as a range image: per azimuth column, its returns as (elevation, range), sorted by
/// elevation. The sensor is at the origin of the scan's frame.
pub struct FreeSpace {
    columns: Vec<Vec<(f32, f32)>>,
}

fn column_of(p: &Point) -> usize {
    let azimuth = p[1].atan2(p[0]); // −π..=π
    let unit = (azimuth + std::f32::consts::PI) / std::f32::consts::TAU;
    ((unit * AZIMUTH_COLUMNS as f32) as usize).min(AZIMUTH_COLUMNS - 1)
}

/// In f64, so that no finite coordinate overflows into an infinite range.
fn elevation_and_range(p: &Point) -> (f32, f32) {
    let [x, y, z] = p.map(f64::from);
    let horizontal = x.hypot(y);
    (z.atan2(horizontal) as f32, horizontal.hypot(z) as f32)
}

/// The nearest range among `returns` (walked away from the point in elevation) that lie within
/// [`SAME_BEAM_RADIANS`] of `edge`, the first of them: one beam's reach.
fn beam_reach<'a>(returns: impl Iterator<Item = &'a (f32, f32)>, edge: f32) -> f32 {
    returns
        .take_while(|(e, _)| (e - edge).abs() <= SAME_BEAM_RADIANS)
        .map(|&(_, r)| r)
        .fold(f32::INFINITY, f32::min)
}

impl FreeSpace {
    /// The range image of a sensor-frame scan (non-finite points are skipped).
    pub fn from_scan(scan: &[Point]) -> Self {
        let mut columns = vec![Vec::new(); AZIMUTH_COLUMNS];
        for p in scan.iter().filter(|p| p.iter().all(|v| v.is_finite())) {
            let (elevation, range) = elevation_and_range(p);
            if range > 0.0 {
                columns[column_of(p)].push((elevation, range));
            }
        }
        for column in &mut columns {
            column.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
        }
        Self { columns }
    }

    /// Whether the beams on both sides of `p` in elevation, in its azimuth column, reached
    /// more than `margin` metres farther than `p`: every return of the nearest beam below it
    /// and of the nearest beam above it.
    pub fn contains(&self, p: &Point, margin: f32) -> bool {
        if !p.iter().all(|v| v.is_finite()) {
            return false;
        }
        let (elevation, range) = elevation_and_range(p);
        if !(range.is_finite() && range > 0.0) {
            return false;
        }
        let column = &self.columns[column_of(p)];
        let above = column.partition_point(|&(e, _)| e < elevation);
        let (Some(&(e_below, _)), Some(&(e_above, _))) = (
            above.checked_sub(1).and_then(|i| column.get(i)),
            column.get(above),
        ) else {
            return false;
        };
        e_above - e_below <= MAX_BEAM_GAP_RADIANS
            && beam_reach(column[..above].iter().rev(), e_below) > range + margin
            && beam_reach(column[above..].iter(), e_above) > range + margin
    }
}

/// `points` without those in the scan's free space (see the module), in order, and how many
/// were removed.
pub fn carve(points: Vec<Point>, scan: &[Point], margin: f32) -> (Vec<Point>, usize) {
    let free = FreeSpace::from_scan(scan);
    let before = points.len();
    let kept: Vec<Point> = points
        .into_iter()
        .filter(|p| !free.contains(p, margin))
        .collect();
    let removed = before - kept.len();
    (kept, removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A wall 20 m ahead (x = 20), seen by beams every 0.4° in elevation over ±5°, in a fan
    /// of azimuths, and a flat ground at z = −1.7 m seen by beams below the horizon.
    fn wall_scan() -> Vec<Point> {
        let mut scan = Vec::new();
        for a in -20..=20 {
            let azimuth = (a as f32 * 0.2).to_radians();
            for e in -12..=12 {
                let elevation = (e as f32 * 0.4).to_radians();
                let r = 20.0 / (azimuth.cos() * elevation.cos());
                scan.push([
                    r * elevation.cos() * azimuth.cos(),
                    r * elevation.cos() * azimuth.sin(),
                    r * elevation.sin(),
                ]);
            }
        }
        scan
    }

    #[test]
    fn a_point_in_front_of_a_seen_wall_is_free_space_and_one_behind_it_is_not() {
        let free = FreeSpace::from_scan(&wall_scan());
        // Between two beams, 5 m in front of the wall: both beams went on to 20 m.
        let between = [15.0, 0.3, 0.1];
        assert!(free.contains(&between, 0.3));
        // On the wall itself, or behind it: kept.
        assert!(!free.contains(&[19.9, 0.3, 0.1], 0.3));
        assert!(!free.contains(&[25.0, 0.3, 0.1], 0.3));
        // The margin: 0.2 m in front of the wall is kept with a 0.3 m margin, not with 0.1.
        assert!(!free.contains(&[19.8, 0.0, 0.07], 0.3));
        assert!(free.contains(&[19.6, 0.0, 0.07], 0.1));
        // Above the highest beam (+4.8°) nothing is known.
        assert!(!free.contains(&[15.0, 0.0, 3.0], 0.3));
        // Outside the fan of azimuths (no returns in that column): kept.
        assert!(!free.contains(&[0.0, 15.0, 0.1], 0.3));
    }

    #[test]
    fn a_beam_reaches_only_as_far_as_its_nearest_return_in_the_column() {
        // One ring at elevation 0 and one at 0.4°, each with two returns in the same azimuth
        // column: a pole at 10 m and the wall behind it at 30 m. A point at 10 m between the
        // rings completes the pole: the beams stopped there, so it is not free space, whatever
        // the order of the returns.
        let at = |e: f32, r: f32, azimuth: f32| -> Point {
            let (e, a) = (e.to_radians(), azimuth.to_radians());
            [r * e.cos() * a.cos(), r * e.cos() * a.sin(), r * e.sin()]
        };
        let point = at(0.2, 10.0, 0.2);
        for order in [[30.0f32, 10.0], [10.0, 30.0]] {
            let scan: Vec<Point> = [0.0f32, 0.4]
                .into_iter()
                .flat_map(|e| [at(e, order[0], 0.1), at(e, order[1], 0.3)])
                .collect();
            assert!(
                !FreeSpace::from_scan(&scan).contains(&point, 0.3),
                "{order:?}"
            );
            // Without the pole's returns the same point is in front of the wall: free.
            let wall: Vec<Point> = scan.into_iter().filter(|p| p[0] > 20.0).collect();
            assert!(FreeSpace::from_scan(&wall).contains(&point, 0.3));
        }
        // A finite but huge coordinate does not overflow into a beam to infinity, and a
        // non-finite point is never carved.
        let far = FreeSpace::from_scan(&[[3e19, 0.0, -1e17], [3e19, 0.0, 1e17]]);
        assert!(far.contains(&[10.0, 0.0, 0.0], 0.3));
        assert!(!far.contains(&[f32::NAN, 0.0, 0.0], 0.3));
    }

    #[test]
    fn a_gap_between_beams_wider_than_adjacent_beams_is_unknown() {
        // Remove the beams between −2° and +2°: the two returns around the horizon are now 4.4°
        // apart, so a point in between is not known to be free.
        let scan: Vec<Point> = wall_scan()
            .into_iter()
            .filter(|p| elevation_and_range(p).0.to_degrees().abs() > 2.1)
            .collect();
        let free = FreeSpace::from_scan(&scan);
        assert!(!free.contains(&[15.0, 0.3, 0.1], 0.3));
        assert!(free.contains(&[15.0, 0.3, 15.0 * (3.0f32).to_radians().tan()], 0.3));
    }

    #[test]
    fn ground_between_rings_is_kept() {
        // Rings of a flat ground at z = −1.73: a point on the ground between two rings has
        // the lower beam stopping nearer than it, so it is not free space.
        let mut scan = Vec::new();
        for e in 0..50 {
            let elevation = (-24.0 + e as f32 * 0.45).to_radians();
            let r = 1.73 / (-elevation).sin();
            for a in 0..900 {
                let azimuth = (a as f32 * 0.4 + 0.2).to_radians();
                let h = r * elevation.cos();
                scan.push([h * azimuth.cos(), h * azimuth.sin(), -1.73]);
            }
        }
        let free = FreeSpace::from_scan(&scan);
        for d in [5.3f32, 8.7, 12.2] {
            assert!(
                !free.contains(&[d, 0.05, -1.73], 0.1),
                "ground at {d} m carved"
            );
            // 0.5 m above the same ground, the beams around it went on to the ground farther.
            assert!(free.contains(&[d, 0.05, -1.23], 0.1), "blob at {d} m kept");
        }
        let (kept, removed) = carve(vec![[8.7, 0.05, -1.73], [8.7, 0.05, -1.23]], &scan, 0.1);
        assert_eq!((kept, removed), (vec![[8.7, 0.05, -1.73]], 1));
    }
}
