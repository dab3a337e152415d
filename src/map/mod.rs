//! The aggregated static ground-truth map (LiDiff's `map_from_scans` recipe), built incrementally:
//! each scan's points go straight into a voxel hash set, so the cost per scan does not grow with the
//! map (the reference re-voxelises the whole map after every scan, O(n²) over a sequence).

use std::collections::HashMap;

use crate::cloud::Cloud;
use crate::geometry::{Point, Pose, VoxelKey, norm, voxel_at_point};
use crate::labels;

mod leave_one_out;
pub use leave_one_out::LeaveOneOutMap;

/// Which point a voxel keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum VoxelMode {
    /// The first point that fell into the voxel (LiDiff's MinkowskiEngine `sparse_quantize`).
    First,
    /// The centroid of every point that fell into the voxel (Open3D's `voxel_down_sample`).
    Centroid,
}

/// Parameters of the map build and the per-scan ground-truth crop (LiDiff's numbers by default).
#[derive(Debug, Clone, serde::Serialize)]
pub struct MapConfig {
    pub voxel_size: f32,
    pub voxel_mode: VoxelMode,
    /// Points within this range of the sensor (the ego vehicle) are dropped.
    pub min_range: f32,
    /// Scans without labels: keep only voxels observed in at least this many scans, a simple
    /// dynamic-object filter (moving things occupy a voxel briefly). 1 keeps everything.
    pub min_scans_per_voxel: u32,
    /// Crop: map points within this 3-D distance of the scan position.
    pub radius: f32,
    /// Crop: keep z > `min_z` in the sensor frame.
    pub min_z: f32,
    /// Crop: optionally keep z < `max_z` (LiDiff's evaluation band uses 4.4).
    pub max_z: Option<f32>,
    /// Crop: keep map points in the `cell_size` × `cell_size` (x, y) cells of the sensor frame that
    /// the scan itself occupies. `None` disables the restriction.
    pub cell_size: Option<f32>,
    /// Each scan's ground truth comes from the map of the *other* scans (see
    /// [`LeaveOneOutMap`]), so a completion is not scored against its own input points.
    pub leave_one_out: bool,
}

impl Default for MapConfig {
    fn default() -> Self {
        Self {
            voxel_size: 0.1,
            voxel_mode: VoxelMode::First,
            min_range: 3.5,
            min_scans_per_voxel: 1,
            radius: 50.0,
            min_z: -4.0,
            max_z: None,
            cell_size: Some(10.0),
            leave_one_out: false,
        }
    }
}

impl MapConfig {
    /// Errors on a setting no map can be built with, naming its flag (an infinite radius
    /// would never finish cropping, a zero voxel would never merge a point).
    pub fn validate(&self) -> crate::Result<()> {
        let bad = |flag: &str, value: f32, rule: &str| {
            Err(crate::Error::invalid(format!(
                "--{flag} {value}: must be {rule}"
            )))
        };
        for (flag, value) in [
            ("voxel-size", self.voxel_size),
            ("radius", self.radius),
            ("cell-size", self.cell_size.unwrap_or(1.0)),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return bad(flag, value, "finite and above 0");
            }
        }
        if self.leave_one_out && self.voxel_size >= TILE_SIZE {
            return bad(
                "voxel-size",
                self.voxel_size,
                &format!("below the {TILE_SIZE} m crop tiles with --leave-one-out"),
            );
        }
        if !(self.min_range.is_finite() && self.min_range >= 0.0) {
            return bad("min-range", self.min_range, "finite and at least 0");
        }
        if !self.min_z.is_finite() {
            return bad("min-z", self.min_z, "finite");
        }
        if let Some(max_z) = self.max_z
            && !(max_z.is_finite() && max_z > self.min_z)
        {
            return bad(
                "max-z",
                max_z,
                &format!("finite and above --min-z {}", self.min_z),
            );
        }
        Ok(())
    }
}

/// 28 bytes per voxel: the map is the one thing whose memory grows with the sequence.
#[derive(Debug, Clone, Copy)]
struct Voxel {
    first: Point,
    label: u32,
    /// The scan the first point came from.
    first_scan: u32,
    scans: u32,
    last_scan: u32,
    count: u32,
}

/// Edge of the square world tiles that index the finished map for crops.
const TILE_SIZE: f32 = 10.0;

/// The static map: one point per voxel, in the world frame.
#[derive(Debug, Default)]
pub struct GroundTruthMap {
    voxels: HashMap<VoxelKey, Voxel>,
    /// Coordinate sums per voxel, kept only in centroid mode.
    sums: HashMap<VoxelKey, [f64; 3]>,
    /// The first point (and its label) of the second scan that reached a voxel, kept only for
    /// leave-one-out ground truth: the voxel's point in the map without its first scan.
    runner_up: HashMap<VoxelKey, (Point, u32)>,
    scans: u32,
    points_in: u64,
    points_kept: u64,
    labelled_scans: u32,
}

/// The finished map with a tile index for fast radius crops.
#[derive(Debug)]
pub struct FrozenMap {
    pub points: Vec<Point>,
    /// Raw label of each point (0 where the scans had none).
    pub labels: Vec<u32>,
    tiles: HashMap<(i32, i32), Vec<u32>>,
}

impl GroundTruthMap {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one scan (sensor frame) taken at `world_from_lidar`.
    pub fn insert_scan(&mut self, cloud: &Cloud, world_from_lidar: &Pose, config: &MapConfig) {
        let scan_index = self.scans;
        self.scans += 1;
        if cloud.labels.is_some() {
            self.labelled_scans += 1;
        }
        self.points_in += cloud.points.len() as u64;
        for (w, raw_label) in map_points(cloud, world_from_lidar, config) {
            self.points_kept += 1;
            let key = voxel_at_point(w, config.voxel_size);
            let v = self.voxels.entry(key).or_insert(Voxel {
                first: w,
                count: 0,
                label: raw_label,
                first_scan: scan_index,
                scans: 0,
                last_scan: u32::MAX,
            });
            v.count += 1;
            if v.last_scan != scan_index {
                if v.scans == 1 && config.leave_one_out {
                    self.runner_up.insert(key, (w, raw_label));
                }
                v.last_scan = scan_index;
                v.scans += 1;
            }
            if config.voxel_mode == VoxelMode::Centroid {
                let sum = self.sums.entry(key).or_insert([0.0; 3]);
                sum[0] += w[0] as f64;
                sum[1] += w[1] as f64;
                sum[2] += w[2] as f64;
            }
        }
    }

    pub fn voxel_count(&self) -> usize {
        self.voxels.len()
    }

    pub fn scans(&self) -> u32 {
        self.scans
    }

    /// Scans that had labels (any: labels then decide which voxels are static).
    pub fn labelled_scans(&self) -> u32 {
        self.labelled_scans
    }

    /// Points offered and points that passed the label and range filters.
    pub fn counts(&self) -> (u64, u64) {
        (self.points_in, self.points_kept)
    }

    /// Ends the build: one point per voxel, sorted by voxel key so the output does not depend on
    /// hash order, and indexed by world tiles.
    pub fn freeze(self, config: &MapConfig) -> FrozenMap {
        let min_scans = min_scans(self.labelled_scans, config);
        self.freeze_where(config, |_, scans| scans >= min_scans)
    }

    /// [`Self::freeze`] keeping the voxels for which `keep(first point, scans that put a point
    /// in it)` holds, instead of the `min_scans_per_voxel` rule.
    pub fn freeze_where(self, config: &MapConfig, keep: impl Fn(Point, u32) -> bool) -> FrozenMap {
        let sums = self.sums;
        let mut entries: Vec<(VoxelKey, Voxel)> = self
            .voxels
            .into_iter()
            .filter(|(_, v)| keep(v.first, v.scans))
            .collect();
        entries.sort_unstable_by_key(|(k, _)| *k);
        let mut points = Vec::with_capacity(entries.len());
        let mut labels = Vec::with_capacity(entries.len());
        let mut tiles: HashMap<(i32, i32), Vec<u32>> = HashMap::new();
        for (key, v) in entries {
            let p = match (config.voxel_mode, sums.get(&key)) {
                (VoxelMode::Centroid, Some(sum)) => {
                    let n = v.count as f64;
                    [
                        (sum[0] / n) as f32,
                        (sum[1] / n) as f32,
                        (sum[2] / n) as f32,
                    ]
                }
                _ => v.first,
            };
            tiles
                .entry(tile_of(p))
                .or_default()
                .push(points.len() as u32);
            points.push(p);
            labels.push(v.label);
        }
        FrozenMap {
            points,
            labels,
            tiles,
        }
    }
}

/// The voxels a map keeps need this many scans: labels, where any scan has them, decide alone
/// (moving objects are labelled); otherwise `--min-scans` filters dynamic objects.
fn min_scans(labelled_scans: u32, config: &MapConfig) -> u32 {
    if labelled_scans > 0 {
        1
    } else {
        config.min_scans_per_voxel.max(1)
    }
}

/// A scan's points that go into the map, in the world frame with their raw labels (0 without):
/// static labels only where the scan has labels, and outside the ego vehicle's `min_range`.
fn map_points<'a>(
    cloud: &'a Cloud,
    world_from_lidar: &'a Pose,
    config: &'a MapConfig,
) -> impl Iterator<Item = (Point, u32)> + 'a {
    cloud.points.iter().enumerate().filter_map(move |(i, p)| {
        let raw_label = cloud.labels.as_ref().map(|l| l[i]);
        if let Some(raw) = raw_label
            && !labels::is_static_labelled(labels::semantic(raw))
        {
            return None;
        }
        if norm(*p) <= config.min_range {
            return None;
        }
        Some((world_from_lidar.transform_point(*p), raw_label.unwrap_or(0)))
    })
}

/// The tile of a world point in a map's crop index.
fn tile_of(p: Point) -> (i32, i32) {
    (
        (p[0] / TILE_SIZE).floor() as i32,
        (p[1] / TILE_SIZE).floor() as i32,
    )
}

/// What a scan's ground-truth crop keeps (LiDiff's recipe): map points within `radius` of the
/// sensor, moved into the sensor frame, z-filtered, in the `cell_size` cells the scan occupies.
struct CropRegion<'a> {
    lidar_from_world: Pose,
    center: Point,
    config: &'a MapConfig,
    occupied: Option<std::collections::HashSet<(i32, i32)>>,
}

impl<'a> CropRegion<'a> {
    fn new(scan: &[Point], world_from_lidar: &Pose, config: &'a MapConfig) -> Option<Self> {
        let lidar_from_world = world_from_lidar.inverse()?;
        let c = world_from_lidar.translation();
        let r = config.radius;
        let occupied = config.cell_size.map(|cell| {
            scan.iter()
                .filter(|p| norm(**p) < r && p[2] > config.min_z)
                .map(|p| ((p[0] / cell).floor() as i32, (p[1] / cell).floor() as i32))
                .collect()
        });
        Some(Self {
            lidar_from_world,
            center: [c.x as f32, c.y as f32, c.z as f32],
            config,
            occupied,
        })
    }

    /// The map tiles that can hold kept points, `margin` tiles wider on every side.
    fn tiles(&self, margin: i32) -> impl Iterator<Item = (i32, i32)> {
        let r = self.config.radius;
        let [cx, cy, _] = self.center;
        let (x0, y0) = tile_of([cx - r, cy - r, 0.0]);
        let (x1, y1) = tile_of([cx + r, cy + r, 0.0]);
        (x0 - margin..=x1 + margin)
            .flat_map(move |tx| (y0 - margin..=y1 + margin).map(move |ty| (tx, ty)))
    }

    /// The world point `w` in the sensor frame, if the crop keeps it.
    fn keep(&self, w: Point) -> Option<Point> {
        let [cx, cy, cz] = self.center;
        let (dx, dy, dz) = (w[0] - cx, w[1] - cy, w[2] - cz);
        let r = self.config.radius;
        if dx * dx + dy * dy + dz * dz >= r * r {
            return None;
        }
        let p = self.lidar_from_world.transform_point(w);
        if p[2] <= self.config.min_z || self.config.max_z.is_some_and(|m| p[2] >= m) {
            return None;
        }
        if let (Some(occ), Some(cell)) = (&self.occupied, self.config.cell_size)
            && !occ.contains(&((p[0] / cell).floor() as i32, (p[1] / cell).floor() as i32))
        {
            return None;
        }
        Some(p)
    }
}

impl FrozenMap {
    /// The map as clouds of at most `max_points` points each (at least 1), in voxel order, with
    /// their labels when `with_labels`: the messages `/map/points` and `/completion/map` are
    /// split into.
    pub fn clouds(&self, max_points: usize, with_labels: bool) -> impl Iterator<Item = Cloud> + '_ {
        let chunk = max_points.max(1);
        (0..self.len()).step_by(chunk).map(move |start| {
            let end = (start + chunk).min(self.len());
            Cloud {
                points: self.points[start..end].to_vec(),
                intensity: None,
                labels: with_labels.then(|| self.labels[start..end].to_vec()),
            }
        })
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// LiDiff's per-scan ground truth for a scan (sensor frame) at `world_from_lidar`: map points
    /// within `radius` of the sensor, moved into the sensor frame, z-filtered, restricted to the
    /// cells the scan occupies. Returns the points with their labels.
    pub fn crop(
        &self,
        scan: &[Point],
        world_from_lidar: &Pose,
        config: &MapConfig,
    ) -> Option<(Vec<Point>, Vec<u32>)> {
        let region = CropRegion::new(scan, world_from_lidar, config)?;
        let mut points = Vec::new();
        let mut labels = Vec::new();
        for tile in region.tiles(0) {
            for &i in self.tiles.get(&tile).into_iter().flatten() {
                if let Some(p) = region.keep(self.points[i as usize]) {
                    points.push(p);
                    labels.push(self.labels[i as usize]);
                }
            }
        }
        Some((points, labels))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(points: Vec<Point>, labels: Option<Vec<u32>>) -> Cloud {
        Cloud {
            points,
            intensity: None,
            labels,
        }
    }

    #[test]
    fn filters_labels_range_and_keeps_one_point_per_voxel() {
        let mut map = GroundTruthMap::new();
        let cfg = MapConfig::default();
        let pts = vec![
            [10.0, 0.0, 0.0],
            [10.01, 0.01, 0.0],
            [1.0, 0.0, 0.0],
            [20.0, 0.0, 0.0],
            [30.0, 0.0, 0.0],
        ];
        map.insert_scan(
            &cloud(pts, Some(vec![40, 40, 40, 252, 1])),
            &Pose::identity(),
            &cfg,
        );
        let frozen = map.freeze(&cfg);
        assert_eq!(frozen.points, vec![[10.0, 0.0, 0.0]]);
        assert_eq!(frozen.labels, vec![40]);
    }

    #[test]
    fn centroid_mode_averages() {
        let mut map = GroundTruthMap::new();
        let cfg = MapConfig {
            voxel_mode: VoxelMode::Centroid,
            ..Default::default()
        };
        map.insert_scan(
            &cloud(vec![[10.02, 0.02, 0.02], [10.04, 0.04, 0.04]], None),
            &Pose::identity(),
            &cfg,
        );
        let p = map.freeze(&cfg).points[0];
        assert!((p[0] - 10.03).abs() < 1e-5 && (p[1] - 0.03).abs() < 1e-5);
    }

    #[test]
    fn dynamic_filter_without_labels_needs_repeated_observations() {
        let mut map = GroundTruthMap::new();
        let cfg = MapConfig {
            min_scans_per_voxel: 2,
            ..Default::default()
        };
        map.insert_scan(
            &cloud(vec![[10.0, 0.0, 0.0], [15.0, 0.0, 0.0]], None),
            &Pose::identity(),
            &cfg,
        );
        map.insert_scan(
            &cloud(vec![[10.0, 0.0, 0.0], [18.0, 0.0, 0.0]], None),
            &Pose::identity(),
            &cfg,
        );
        assert_eq!(map.freeze(&cfg).points, vec![[10.0, 0.0, 0.0]]);
    }

    #[test]
    fn crop_respects_radius_z_and_cells() {
        let mut map = GroundTruthMap::new();
        let cfg = MapConfig::default();
        let pts = vec![
            [10.0, 0.0, 0.0],
            [60.0, 0.0, 0.0],
            [10.0, 0.0, -5.0],
            [-30.0, 0.0, 0.0],
            [10.0, 5.0, 1.0],
        ];
        map.insert_scan(&cloud(pts, None), &Pose::identity(), &cfg);
        let frozen = map.freeze(&cfg);
        let pose = Pose::from_translation_rotation(
            nalgebra::Vector3::new(1.0, 0.0, 0.0),
            Default::default(),
        );
        // The scan occupies only the cell x ∈ [0, 10), y ∈ [0, 10) of the sensor frame.
        let (gt, _) = frozen.crop(&[[5.0, 5.0, 0.0]], &pose, &cfg).unwrap();
        assert_eq!(gt, vec![[9.0, 0.0, 0.0], [9.0, 5.0, 1.0]]);
        let no_cells = MapConfig {
            cell_size: None,
            ..Default::default()
        };
        let (gt, _) = frozen.crop(&[[5.0, 5.0, 0.0]], &pose, &no_cells).unwrap();
        assert_eq!(gt.len(), 3, "{gt:?}");
    }
}
