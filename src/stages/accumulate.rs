//! `complete --accumulate`: the drive's completions, each moved into the world frame, in the
//! voxel map `map` builds ([`GroundTruthMap`]), so memory grows with the map, not the drive.
//!
//! Every completion is a sample with its own noise, so one completion's stray points land in
//! voxels no other completion confirms, while a surface is completed again by every scan that
//! has it in range. A voxel is kept when at least `min_fraction` of the completions whose range
//! covers it put a point in it (and at least one): a vote that, unlike a fixed count, means the
//! same at the ends of the drive (few scans in range) and in its middle (many), and at any speed.

use crate::cloud::Cloud;
use crate::geometry::{Point, Pose};
use crate::map::{FrozenMap, GroundTruthMap, MapConfig};

/// Options of the accumulated map.
#[derive(Debug, Clone)]
pub struct AccumulateOptions {
    /// The map's voxel size, ego range filter and voxel mode (`map`'s defaults).
    pub config: MapConfig,
    /// The share of the completions covering a voxel that must put a point in it; 0 keeps
    /// every voxel any completion reached.
    pub min_fraction: f32,
    /// `/completion/map` is split into messages of at most this many points.
    pub max_points_per_message: usize,
}

/// The default vote, chosen on a validation drive (seed 101, docs/drive-map.md).
pub const DEFAULT_MIN_FRACTION: f32 = 0.1;

impl Default for AccumulateOptions {
    fn default() -> Self {
        Self {
            config: MapConfig::default(),
            min_fraction: DEFAULT_MIN_FRACTION,
            max_points_per_message: 2_000_000,
        }
    }
}

/// The accumulating map with the sensor position of every completion in it.
pub struct DriveMap {
    map: GroundTruthMap,
    /// Sensor positions in the world frame, one per completion (12 bytes each).
    positions: Vec<Point>,
    /// How far a completion reaches from its sensor (the model's `max_range`).
    range: f32,
    /// The first completion's scan stamp and world frame: the map's stamp (as `map` stamps
    /// `/map/points`, so `eval` pairs the two maps) and frame.
    first: Option<(u64, String)>,
}

impl DriveMap {
    pub fn new(range: f32) -> Self {
        Self {
            map: GroundTruthMap::new(),
            positions: Vec::new(),
            range,
            first: None,
        }
    }

    /// Adds a completion (sensor frame) of the scan stamped `timestamp_nanos`, taken at
    /// `world_from_lidar` in `world_frame`.
    pub fn insert(
        &mut self,
        completion: &Cloud,
        world_from_lidar: &Pose,
        world_frame: &str,
        timestamp_nanos: u64,
        config: &MapConfig,
    ) {
        self.map.insert_scan(completion, world_from_lidar, config);
        let t = world_from_lidar.translation();
        self.positions.push([t.x as f32, t.y as f32, t.z as f32]);
        self.first
            .get_or_insert_with(|| (timestamp_nanos, world_frame.to_string()));
    }

    /// The voted map, with its stamp and frame (`None` if no completion was added).
    pub fn finish(self, options: &AccumulateOptions) -> Option<(FrozenMap, u64, String)> {
        let (stamp, world) = self.first?;
        let coverage = Coverage::new(self.positions, self.range);
        let fraction = options.min_fraction;
        let map = self.map.freeze_where(&options.config, |p, votes| {
            votes as f32 >= (fraction * coverage.count(p) as f32).max(1.0)
        });
        Some((map, stamp, world))
    }
}

/// Counts the sensor positions within a range of a point; positions sorted by x so a query
/// looks only at the slice of the drive within range along x.
struct Coverage {
    positions: Vec<Point>,
    range: f32,
}

impl Coverage {
    fn new(mut positions: Vec<Point>, range: f32) -> Self {
        positions.sort_by(|a, b| a[0].total_cmp(&b[0]));
        Self { positions, range }
    }

    fn count(&self, p: Point) -> usize {
        let lo = self.positions.partition_point(|q| q[0] < p[0] - self.range);
        let r2 = self.range * self.range;
        self.positions[lo..]
            .iter()
            .take_while(|q| q[0] <= p[0] + self.range)
            .filter(|q| {
                let d = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
                d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= r2
            })
            .count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coverage_counts_positions_in_range() {
        let c = Coverage::new(
            vec![
                [0.0, 0.0, 0.0],
                [30.0, 0.0, 0.0],
                [-5.0, 40.0, 0.0],
                [100.0, 0.0, 0.0],
            ],
            50.0,
        );
        assert_eq!(c.count([10.0, 0.0, 0.0]), 3);
        assert_eq!(c.count([80.0, 0.0, 0.0]), 2);
        assert_eq!(c.count([500.0, 0.0, 0.0]), 0);
    }

    #[test]
    fn a_voxel_needs_its_share_of_the_covering_completions() {
        let config = MapConfig {
            min_range: 0.0,
            ..MapConfig::default()
        };
        // Ten completions from one place: a wall point in all of them, a stray point in one.
        for (fraction, expected) in [(0.0, 2), (0.1, 2), (0.2, 1), (1.0, 1)] {
            let mut d = DriveMap::new(50.0);
            for i in 0..10 {
                let mut points = vec![[10.0, 0.0, 0.0]];
                if i == 0 {
                    points.push([0.0, 20.0, 0.0]);
                }
                d.insert(
                    &Cloud::from_points(points),
                    &Pose::identity(),
                    "map",
                    5,
                    &config,
                );
            }
            let options = AccumulateOptions {
                config: config.clone(),
                min_fraction: fraction,
                ..Default::default()
            };
            let (map, stamp, world) = d.finish(&options).unwrap();
            assert_eq!(
                (map.len(), stamp, world.as_str()),
                (expected, 5, "map"),
                "{fraction}"
            );
        }
    }
}
