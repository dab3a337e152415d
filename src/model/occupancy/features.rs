//! The bird's-eye grid of the occupancy stage: what a cell of the scan looks like around it
//! (its features) and what the ground truth holds in it (its targets).
//!
//! Every cell's features are its own column of scan points, how much of its neighbourhood the
//! scan occupies at several scales, and whether it lies behind what the sensor hit first in
//! its direction. The last is what tells an occluded cell (a road behind a parked car, which
//! the ground truth fills) from free space the beams crossed (which it leaves empty).

use crate::geometry::{Point, norm};

use super::OccupancyConfig;

/// Range assumed along an azimuth with no return in a slice, metres: beyond every crop.
const NO_RETURN: f32 = 80.0;

/// The occluded-distance features are clamped to ±this many times their scale.
const OCCLUSION_CLAMP: f32 = 3.0;

/// Metres per unit of the occluded-distance features.
const OCCLUSION_SCALE: f32 = 5.0;

/// The cells of the crop and their features, `[cells, features]` row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct CellFeatures {
    /// Grid index (`i * side + j`) of each cell, in increasing order.
    pub cells: Vec<u32>,
    pub values: Vec<f32>,
}

/// Grid geometry, from the configuration.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Grid {
    pub side: usize,
    pub cell: f32,
    pub radius: f32,
    pub z0: f32,
    pub slice: f32,
    pub slices: usize,
}

impl Grid {
    pub fn new(config: &OccupancyConfig) -> Self {
        Self {
            side: config.side(),
            cell: config.cell,
            radius: config.radius,
            z0: config.min_z,
            slice: config.slice,
            slices: config.slices,
        }
    }

    /// The (cell, slice) of a point, if inside the grid.
    pub fn locate(&self, p: Point) -> Option<(usize, usize)> {
        let i = ((p[0] + self.radius) / self.cell).floor();
        let j = ((p[1] + self.radius) / self.cell).floor();
        let side = self.side as f32;
        if !(i >= 0.0 && i < side && j >= 0.0 && j < side) {
            return None;
        }
        let k = self.slice_of(p[2])?;
        Some((i as usize * self.side + j as usize, k))
    }

    /// Each grid cell's row among `cells` (a crop's cells, as a prediction or its targets
    /// hold them), `u32::MAX` for the cells outside them: for [`Self::locate_row`].
    pub fn rows(&self, cells: &[u32]) -> Vec<u32> {
        let mut rows = vec![u32::MAX; self.side * self.side];
        for (row, &c) in cells.iter().enumerate() {
            rows[c as usize] = row as u32;
        }
        rows
    }

    /// The (row, slice) of a point among the crop cells that `rows` ([`Self::rows`]) numbers,
    /// if it lies in one of them.
    pub fn locate_row(&self, p: Point, rows: &[u32]) -> Option<(usize, usize)> {
        let (cell, k) = self.locate(p)?;
        let row = rows[cell];
        (row != u32::MAX).then_some((row as usize, k))
    }

    /// The slice of a height, if inside the grid's slices (a NaN is in none).
    pub fn slice_of(&self, z: f32) -> Option<usize> {
        let k = ((z - self.z0) / self.slice).floor();
        (k >= 0.0 && k < self.slices as f32).then_some(k as usize)
    }

    /// The centre (x, y) of a cell.
    pub fn centre(&self, cell: usize) -> (f32, f32) {
        let (i, j) = (cell / self.side, cell % self.side);
        (
            (i as f32 + 0.5) * self.cell - self.radius,
            (j as f32 + 0.5) * self.cell - self.radius,
        )
    }

    /// The height of slice `k`'s centre.
    pub fn slice_centre(&self, k: usize) -> f32 {
        self.z0 + (k as f32 + 0.5) * self.slice
    }
}

/// The cells the ground truth can hold: within `radius` of the sensor, in the `tile` × `tile`
/// (x, y) squares of the sensor frame that hold a scan point within `map`'s crop (3-D radius,
/// above `min_z`), as `map` crops its ground truth.
pub fn crop_cells(scan: &[Point], config: &OccupancyConfig) -> Vec<u32> {
    let grid = Grid::new(config);
    let tile = |v: f32| (v / config.tile).floor() as i64;
    let mut tiles: Vec<(i64, i64)> = scan
        .iter()
        .filter(|p| in_map_crop(**p, config))
        .map(|p| (tile(p[0]), tile(p[1])))
        .collect();
    tiles.sort_unstable();
    tiles.dedup();
    (0..grid.side * grid.side)
        .filter(|&c| {
            let (x, y) = grid.centre(c);
            x.hypot(y) < config.radius && tiles.binary_search(&(tile(x), tile(y))).is_ok()
        })
        .map(|c| c as u32)
        .collect()
}

/// Whether `map` counts the scan point `p` to mark its tile: within the radius (in 3-D, as
/// `map` measures it) and above `min_z`. A NaN fails both tests.
fn in_map_crop(p: Point, config: &OccupancyConfig) -> bool {
    norm(p) < config.radius && p[2] > config.min_z
}

/// Point counts per (slice, cell), `[slices][side * side]`.
fn counts(points: &[Point], grid: &Grid) -> Vec<Vec<f32>> {
    let mut out = vec![vec![0.0f32; grid.side * grid.side]; grid.slices];
    for &p in points {
        if let Some((cell, k)) = grid.locate(p) {
            out[k][cell] += 1.0;
        }
    }
    out
}

/// The mean of `occupied` over the `w` × `w` window around every cell, the grid padded with
/// zeros (the window always divides by w²), by a summed-area table.
fn box_mean(occupied: &[f32], side: usize, w: usize) -> Vec<f32> {
    let stride = side + 1;
    let mut sat = vec![0.0f64; stride * stride];
    for i in 0..side {
        let mut row = 0.0f64;
        for j in 0..side {
            row += occupied[i * side + j] as f64;
            sat[(i + 1) * stride + j + 1] = sat[i * stride + j + 1] + row;
        }
    }
    let half = (w / 2) as isize;
    let clamp = |v: isize| v.clamp(0, side as isize) as usize;
    let area = (w * w) as f64;
    let mut out = vec![0.0f32; side * side];
    for i in 0..side as isize {
        let (i0, i1) = (clamp(i - half), clamp(i + half + 1));
        for j in 0..side as isize {
            let (j0, j1) = (clamp(j - half), clamp(j + half + 1));
            let sum = sat[i1 * stride + j1] - sat[i0 * stride + j1] - sat[i1 * stride + j0]
                + sat[i0 * stride + j0];
            out[i as usize * side + j as usize] = (sum / area) as f32;
        }
    }
    out
}

/// The azimuth bin of a direction.
fn azimuth_bin(x: f32, y: f32, bins: usize) -> usize {
    let a = (y.atan2(x) + std::f32::consts::PI) / std::f32::consts::TAU;
    ((a * bins as f32) as usize) % bins
}

/// Per slice and azimuth bin, the horizontal range of the nearest scan return.
fn first_returns(scan: &[Point], grid: &Grid, bins: usize) -> Vec<Vec<f32>> {
    let mut near = vec![vec![NO_RETURN; bins]; grid.slices];
    for &p in scan {
        let Some(k) = grid
            .slice_of(p[2])
            .filter(|_| p[0].is_finite() && p[1].is_finite())
        else {
            continue;
        };
        let b = azimuth_bin(p[0], p[1], bins);
        let r = p[0].hypot(p[1]);
        let slot = &mut near[k][b];
        *slot = slot.min(r);
    }
    near
}

/// The features of `cells` for a raw sensor-frame scan. Per cell, in this order: per slice
/// `ln(1 + points)`; per window and slice the occupied share of the window; per slice how far
/// the cell lies behind the nearest return in its direction (÷ 5 m, clamped to ±3); the same
/// over all slices; and the cell's range ÷ the radius.
pub fn cell_features(scan: &[Point], cells: &[u32], config: &OccupancyConfig) -> CellFeatures {
    let grid = Grid::new(config);
    let side = grid.side;
    let counts = counts(scan, &grid);
    let occupied: Vec<Vec<f32>> = counts
        .iter()
        .map(|c| c.iter().map(|&n| f32::from(n > 0.0)).collect())
        .collect();
    let pooled: Vec<Vec<Vec<f32>>> = config
        .windows
        .iter()
        .map(|&w| occupied.iter().map(|o| box_mean(o, side, w)).collect())
        .collect();
    let near = first_returns(scan, &grid, config.azimuth_bins);
    let nearest_any: Vec<f32> = (0..config.azimuth_bins)
        .map(|b| near.iter().map(|n| n[b]).fold(NO_RETURN, f32::min))
        .collect();
    let behind = |r: f32, first: f32| {
        ((r - first) / OCCLUSION_SCALE).clamp(-OCCLUSION_CLAMP, OCCLUSION_CLAMP)
    };
    let width = config.feature_count();
    let mut values = Vec::with_capacity(cells.len() * width);
    for &c in cells {
        let c = c as usize;
        let (x, y) = grid.centre(c);
        let r = x.hypot(y);
        let b = azimuth_bin(x, y, config.azimuth_bins);
        values.extend(counts.iter().map(|n| n[c].ln_1p()));
        for windows in &pooled {
            values.extend(windows.iter().map(|m| m[c]));
        }
        values.extend(near.iter().map(|n| behind(r, n[b])));
        values.push(behind(r, nearest_any[b]));
        values.push(r / config.radius);
    }
    debug_assert_eq!(values.len(), cells.len() * width);
    CellFeatures {
        cells: cells.to_vec(),
        values,
    }
}

/// The ground truth of `cells`: per (cell, slice), whether a ground-truth point lies in it, and
/// the mean height of those points from the slice's centre in slices (0 where none), both
/// `[cells, slices]` row-major.
pub fn cell_targets(
    ground_truth: &[Point],
    cells: &[u32],
    config: &OccupancyConfig,
) -> (Vec<f32>, Vec<f32>) {
    let grid = Grid::new(config);
    let slices = grid.slices;
    let rows = grid.rows(cells);
    let mut count = vec![0.0f32; cells.len() * slices];
    let mut height = vec![0.0f32; cells.len() * slices];
    for &p in ground_truth {
        let Some((row, k)) = grid.locate_row(p, &rows) else {
            continue;
        };
        let at = row * slices + k;
        count[at] += 1.0;
        height[at] += (p[2] - grid.slice_centre(k)) / grid.slice;
    }
    let occupied = count.iter().map(|&n| f32::from(n > 0.0)).collect();
    let mean = height
        .iter()
        .zip(&count)
        .map(|(&h, &n)| if n > 0.0 { h / n } else { 0.0 })
        .collect();
    (occupied, mean)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> OccupancyConfig {
        OccupancyConfig {
            radius: 4.0,
            cell: 0.5,
            tile: 2.0,
            windows: vec![3],
            slices: 4,
            min_z: -2.0,
            slice: 1.0,
            azimuth_bins: 8,
            ..OccupancyConfig::default()
        }
    }

    #[test]
    fn box_mean_matches_a_brute_force_window_with_zero_padding() {
        let side = 7;
        let occupied: Vec<f32> = (0..side * side)
            .map(|i| ((i * 7) % 3 == 0) as u8 as f32)
            .collect();
        for w in [1, 3, 5] {
            let fast = box_mean(&occupied, side, w);
            for i in 0..side as isize {
                for j in 0..side as isize {
                    let h = (w / 2) as isize;
                    let mut sum = 0.0;
                    for a in i - h..=i + h {
                        for b in j - h..=j + h {
                            if (0..side as isize).contains(&a) && (0..side as isize).contains(&b) {
                                sum += occupied[a as usize * side + b as usize];
                            }
                        }
                    }
                    let want = sum / (w * w) as f32;
                    assert!(
                        (fast[i as usize * side + j as usize] - want).abs() < 1e-6,
                        "w {w} ({i}, {j})"
                    );
                }
            }
        }
    }

    #[test]
    fn crop_cells_are_the_occupied_tiles_within_the_radius() {
        let config = config();
        // One point in the tile x ∈ [0, 2), y ∈ [0, 2).
        let cells = crop_cells(&[[1.0, 1.0, 0.0]], &config);
        let grid = Grid::new(&config);
        assert_eq!(cells.len(), 16);
        for c in cells {
            let (x, y) = grid.centre(c as usize);
            assert!((0.0..2.0).contains(&x) && (0.0..2.0).contains(&y));
        }
        // As `map` counts them: a point at or below min_z, or at the radius in 3-D (here its
        // x-y distance is inside), marks no tile.
        let r = config.radius;
        let low = [1.0, 1.0, config.min_z];
        let far = [r * 0.8, 0.0, r * 0.7];
        assert!(crop_cells(&[low, far], &config).is_empty());
        assert!(!crop_cells(&[[r * 0.8, 0.0, r * 0.5]], &config).is_empty());
    }

    #[test]
    fn features_count_points_and_see_what_lies_behind_a_return() {
        let config = config();
        let grid = Grid::new(&config);
        // A wall point at x = 1.2 (slice 2: z in [0, 1)), straight ahead.
        let scan = vec![[1.2, 0.1, 0.5], [1.3, 0.1, 0.5]];
        let at = |x: f32, y: f32| grid.locate([x, y, 0.5]).unwrap().0 as u32;
        let (hit, behind, before) = (at(1.2, 0.1), at(3.2, 0.1), at(0.2, 0.1));
        let f = cell_features(&scan, &[before, hit, behind], &config);
        let width = config.feature_count();
        assert_eq!(f.values.len(), 3 * width);
        let row = |r: usize| &f.values[r * width..(r + 1) * width];
        // ln(1 + 2) in slice 2 of the hit cell, nothing elsewhere.
        assert!((row(1)[2] - 3f32.ln()).abs() < 1e-6);
        assert_eq!(row(0)[2], 0.0);
        // The occlusion feature of slice 2: behind the wall positive, before it negative.
        let occlusion = config.slices + config.windows.len() * config.slices + 2;
        assert!(row(2)[occlusion] > 0.0 && row(0)[occlusion] < 0.0);
        // The last feature is the range over the radius.
        let (x, y) = grid.centre(behind as usize);
        assert!((row(2)[width - 1] - x.hypot(y) / config.radius).abs() < 1e-6);
    }

    #[test]
    fn targets_mark_occupied_slices_with_their_mean_height() {
        let config = config();
        let grid = Grid::new(&config);
        let gt = vec![[1.2, 0.1, 0.25], [1.3, 0.2, 0.75], [9.0, 9.0, 0.0]];
        let cell = grid.locate(gt[0]).unwrap().0 as u32;
        let (occupied, height) = cell_targets(&gt, &[cell], &config);
        assert_eq!(occupied, vec![0.0, 0.0, 1.0, 0.0]);
        // Mean of -0.25 and +0.25 slices from the centre of slice 2 (z = 0.5).
        assert!(height[2].abs() < 1e-6);
    }
}
