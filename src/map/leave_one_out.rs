//! Leave-one-out ground truth: scan k's ground truth is the crop of the map built from every
//! scan *but* k. The plain map holds each scan's own points, so a completion that returns its
//! input scores a precision near 1 by construction; against the other scans' map it does not.
//!
//! Building one map per scan would cost N builds. Instead the one build keeps, per voxel, what
//! the map without any single scan needs: the scan its first point came from, the first point of
//! the second scan that reached it (the voxel's point once the first scan is left out), and the
//! coordinate sums (centroid mode). At crop time scan k's own share of each voxel is recomputed
//! from scan k itself and taken out.

use std::collections::HashMap;

use super::{
    CropRegion, GroundTruthMap, MapConfig, Voxel, VoxelMode, map_points, min_scans, tile_of,
};
use crate::cloud::Cloud;
use crate::geometry::{Point, Pose, VoxelKey, voxel_at_point};

/// A voxel with what the map without any one scan needs of it.
#[derive(Debug)]
struct Entry {
    key: VoxelKey,
    voxel: Voxel,
    runner_up: Option<(Point, u32)>,
    sum: Option<[f64; 3]>,
}

/// Every voxel of a build made with `leave_one_out`, unfiltered, indexed by world tiles.
#[derive(Debug)]
pub struct LeaveOneOutMap {
    entries: Vec<Entry>,
    tiles: HashMap<(i32, i32), Vec<u32>>,
    labelled_scans: u32,
}

impl LeaveOneOutMap {
    /// Takes the voxels of `map`, which must have been built with `config.leave_one_out` (else
    /// no voxel knows its runner-up and a scan's unique voxels would keep its own point).
    pub fn new(map: &GroundTruthMap) -> Self {
        let mut entries: Vec<Entry> = map
            .voxels
            .iter()
            .map(|(key, voxel)| Entry {
                key: *key,
                voxel: *voxel,
                runner_up: map.runner_up.get(key).copied(),
                sum: map.sums.get(key).copied(),
            })
            .collect();
        entries.sort_unstable_by_key(|e| e.key);
        let mut tiles: HashMap<(i32, i32), Vec<u32>> = HashMap::new();
        for (i, e) in entries.iter().enumerate() {
            tiles
                .entry(tile_of(e.voxel.first))
                .or_default()
                .push(i as u32);
        }
        Self {
            entries,
            tiles,
            labelled_scans: map.labelled_scans,
        }
    }

    /// Scan `index`'s ground truth: the crop, with this scan's cells, of the map of the other
    /// scans, with their labels. `scan` and `world_from_lidar` must be what the build was given
    /// as scan `index`. `None` for a singular pose.
    pub fn crop(
        &self,
        scan: &Cloud,
        index: u32,
        world_from_lidar: &Pose,
        config: &MapConfig,
    ) -> Option<(Vec<Point>, Vec<u32>)> {
        let region = CropRegion::new(&scan.points, world_from_lidar, config)?;
        // This scan's points per voxel (count, coordinate sums), exactly as the build saw them.
        let mut own: HashMap<VoxelKey, (u32, [f64; 3])> = HashMap::new();
        for (w, _) in map_points(scan, world_from_lidar, config) {
            let e = own
                .entry(voxel_at_point(w, config.voxel_size))
                .or_insert((0, [0.0; 3]));
            e.0 += 1;
            for (sum, v) in e.1.iter_mut().zip(w) {
                *sum += v as f64;
            }
        }
        let others_labelled = self.labelled_scans - u32::from(scan.labels.is_some());
        let needed = min_scans(others_labelled, config);
        // A voxel is indexed by its first point, which may lie one tile over from the point it
        // has without this scan (`MapConfig::validate` keeps voxels smaller than a tile).
        let mut kept = Vec::new();
        for tile in region.tiles(1) {
            for &i in self.tiles.get(&tile).into_iter().flatten() {
                let e = &self.entries[i as usize];
                let mine = own.get(&e.key);
                if e.voxel.scans - u32::from(mine.is_some()) < needed {
                    continue;
                }
                let Some((point, label)) = e.without(index, mine, config.voxel_mode) else {
                    continue;
                };
                if let Some(p) = region.keep(point) {
                    kept.push((tile_of(point), e.key, p, label));
                }
            }
        }
        // The order the map without this scan crops in: by the tile of each voxel's point,
        // then by voxel key.
        kept.sort_unstable_by_key(|(tile, key, _, _)| (*tile, *key));
        Some(kept.into_iter().map(|(_, _, p, l)| (p, l)).unzip())
    }
}

impl Entry {
    /// The voxel's point and label in the map without scan `index`, whose own points in it are
    /// `mine` (count, sums). Sums of f32 coordinates in f64 are exact while a voxel's
    /// coordinates span fewer than ~29 binary orders of magnitude (true away from the world
    /// origin's axes), and then the subtraction gives the other scans' sum exactly; a voxel
    /// straddling an axis at 1e-13 m could round its centroid by one f32 ulp.
    fn without(
        &self,
        index: u32,
        mine: Option<&(u32, [f64; 3])>,
        mode: VoxelMode,
    ) -> Option<(Point, u32)> {
        let (first, label) = if self.voxel.first_scan == index {
            self.runner_up?
        } else {
            (self.voxel.first, self.voxel.label)
        };
        match (mode, self.sum) {
            (VoxelMode::Centroid, Some(sum)) => {
                let (n, own) = mine.copied().unwrap_or((0, [0.0; 3]));
                let count = (self.voxel.count - n) as f64;
                let c = |a: usize| ((sum[a] - own[a]) / count) as f32;
                Some(([c(0), c(1), c(2)], label))
            }
            _ => Some((first, label)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::FrozenMap;

    fn cloud(points: Vec<Point>) -> Cloud {
        Cloud {
            points,
            intensity: None,
            labels: None,
        }
    }

    fn sorted(mut points: Vec<Point>) -> Vec<[u32; 3]> {
        let mut bits: Vec<[u32; 3]> = points
            .drain(..)
            .map(|p| [p[0].to_bits(), p[1].to_bits(), p[2].to_bits()])
            .collect();
        bits.sort_unstable();
        bits
    }

    /// Three scans that share voxels (the same wall seen from three poses), some voxels seen by
    /// one scan only, and one voxel whose first point comes from the scan left out.
    fn scans() -> Vec<(Cloud, Pose)> {
        let mut out = Vec::new();
        for k in 0..3 {
            let shift = 0.37 * k as f64;
            let pose = Pose::from_translation_rotation(
                nalgebra::Vector3::new(shift, 0.1 * k as f64, 0.0),
                Default::default(),
            );
            let mut points = Vec::new();
            for i in 0..200 {
                let t = i as f32 * 0.043;
                // A wall at world x = 12 and the ground, both shared.
                points.push([
                    12.0 - shift as f32,
                    t - 4.0,
                    0.013 * (i % 7) as f32 + 0.01 * k as f32,
                ]);
                points.push([5.0 + t - shift as f32, 1.5 + 0.02 * k as f32, -1.7]);
            }
            // Seen by this scan only.
            points.push([20.0 + k as f32, -6.0, 0.5]);
            out.push((cloud(points), pose));
        }
        out
    }

    fn check(mode: VoxelMode, min_scans_per_voxel: u32) {
        let config = MapConfig {
            voxel_mode: mode,
            min_scans_per_voxel,
            leave_one_out: true,
            ..MapConfig::default()
        };
        let scans = scans();
        let mut all = GroundTruthMap::new();
        for (c, p) in &scans {
            all.insert_scan(c, p, &config);
        }
        let loo = LeaveOneOutMap::new(&all);
        let mut saw_a_difference = false;
        for (k, (scan, pose)) in scans.iter().enumerate() {
            let mut without = GroundTruthMap::new();
            for (j, (c, p)) in scans.iter().enumerate() {
                if j != k {
                    without.insert_scan(c, p, &config);
                }
            }
            let frozen: FrozenMap = without.freeze(&config);
            let (expected, _) = frozen.crop(&scan.points, pose, &config).unwrap();
            let (got, _) = loo.crop(scan, k as u32, pose, &config).unwrap();
            assert!(!expected.is_empty());
            assert_eq!(
                got, expected,
                "scan {k}, {mode:?}: the same points in the same order"
            );
            let plain = all_map(&scans, &config)
                .crop(&scan.points, pose, &config)
                .unwrap()
                .0;
            saw_a_difference |= sorted(plain) != sorted(got);
        }
        assert!(
            saw_a_difference,
            "the fixture must make leave-one-out differ from the plain map"
        );
    }

    fn all_map(scans: &[(Cloud, Pose)], config: &MapConfig) -> FrozenMap {
        let mut map = GroundTruthMap::new();
        for (c, p) in scans {
            map.insert_scan(c, p, config);
        }
        map.freeze(config)
    }

    #[test]
    fn equals_the_crop_of_the_map_without_the_scan_in_first_mode() {
        check(VoxelMode::First, 1);
    }

    #[test]
    fn equals_the_crop_of_the_map_without_the_scan_in_centroid_mode() {
        check(VoxelMode::Centroid, 1);
    }

    #[test]
    fn min_scans_counts_the_other_scans_only() {
        check(VoxelMode::First, 2);
        check(VoxelMode::Centroid, 2);
    }
}
