//! Point clouds with optional per-point fields, and scans (a cloud at a timestamp and pose).

use crate::geometry::{Point, Pose};

/// A point set with optional per-point fields. All present fields have `points.len()` entries.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cloud {
    pub points: Vec<Point>,
    /// Reflectance in 0..1 as the KITTI scanners report it.
    pub intensity: Option<Vec<f32>>,
    /// Raw SemanticKITTI labels: `semantic | instance << 16`.
    pub labels: Option<Vec<u32>>,
}

impl Cloud {
    pub fn from_points(points: Vec<Point>) -> Self {
        Self {
            points,
            intensity: None,
            labels: None,
        }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Keeps the points for which `keep(index)` is true, with their fields.
    pub fn retain_indices(&mut self, mut keep: impl FnMut(usize) -> bool) {
        let mask: Vec<bool> = (0..self.points.len()).map(&mut keep).collect();
        fn filter<T: Copy>(values: &mut Vec<T>, mask: &[bool]) {
            let mut i = 0;
            values.retain(|_| {
                let k = mask[i];
                i += 1;
                k
            });
        }
        filter(&mut self.points, &mask);
        if let Some(v) = self.intensity.as_mut() {
            filter(v, &mask);
        }
        if let Some(v) = self.labels.as_mut() {
            filter(v, &mask);
        }
    }

    /// The same points moved by `pose`.
    pub fn transformed(&self, pose: &Pose) -> Cloud {
        Cloud {
            points: self
                .points
                .iter()
                .map(|p| pose.transform_point(*p))
                .collect(),
            intensity: self.intensity.clone(),
            labels: self.labels.clone(),
        }
    }
}

/// One LiDAR sweep: its cloud in the sensor frame, when it was taken and where the sensor was.
#[derive(Debug, Clone, PartialEq)]
pub struct Scan {
    /// The dataset's frame index (file number), kept so messages can be traced back to files.
    pub index: usize,
    pub timestamp_nanos: u64,
    pub world_from_lidar: Pose,
    pub cloud: Cloud,
}
