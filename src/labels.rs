//! The SemanticKITTI label vocabulary and the devkit's colour per class, embedded so a binary
//! needs no data files to colour a scan (the table is `semantickitti-colors.tsv` of the devkit).

/// `(id, name, [r, g, b])` for every SemanticKITTI class.
pub const CLASSES: &[(u16, &str, [u8; 3])] = &[
    (0, "unlabeled", [0, 0, 0]),
    (1, "outlier", [255, 0, 0]),
    (10, "car", [100, 150, 245]),
    (11, "bicycle", [100, 230, 245]),
    (13, "bus", [100, 80, 250]),
    (15, "motorcycle", [30, 60, 150]),
    (16, "on-rails", [0, 0, 255]),
    (18, "truck", [80, 30, 180]),
    (20, "other-vehicle", [0, 0, 255]),
    (30, "person", [255, 30, 30]),
    (31, "bicyclist", [255, 40, 200]),
    (32, "motorcyclist", [150, 30, 90]),
    (40, "road", [255, 0, 255]),
    (44, "parking", [255, 150, 255]),
    (48, "sidewalk", [75, 0, 75]),
    (49, "other-ground", [175, 0, 75]),
    (50, "building", [255, 200, 0]),
    (51, "fence", [255, 120, 50]),
    (52, "other-structure", [255, 150, 0]),
    (60, "lane-marking", [150, 255, 170]),
    (70, "vegetation", [0, 175, 0]),
    (71, "trunk", [135, 60, 0]),
    (72, "terrain", [150, 240, 80]),
    (80, "pole", [255, 240, 150]),
    (81, "traffic-sign", [255, 0, 0]),
    (99, "other-object", [50, 255, 255]),
    (252, "moving-car", [100, 150, 245]),
    (253, "moving-bicyclist", [255, 40, 200]),
    (254, "moving-person", [255, 30, 30]),
    (255, "moving-motorcyclist", [150, 30, 90]),
    (256, "moving-on-rails", [0, 0, 255]),
    (257, "moving-bus", [100, 80, 250]),
    (258, "moving-truck", [80, 30, 180]),
    (259, "moving-other-vehicle", [0, 0, 255]),
];

/// The semantic class of a raw SemanticKITTI label (the lower 16 bits).
pub fn semantic(raw_label: u32) -> u16 {
    (raw_label & 0xFFFF) as u16
}

/// The instance id of a raw SemanticKITTI label (the upper 16 bits).
pub fn instance(raw_label: u32) -> u16 {
    (raw_label >> 16) as u16
}

/// The devkit colour of a class; unknown ids are drawn grey rather than black so they stay visible.
pub fn color(semantic: u16) -> [u8; 3] {
    CLASSES
        .iter()
        .find(|(id, _, _)| *id == semantic)
        .map(|(_, _, rgb)| *rgb)
        .unwrap_or([128, 128, 128])
}

/// The class name, if the id is a SemanticKITTI class.
pub fn name(semantic: u16) -> Option<&'static str> {
    CLASSES
        .iter()
        .find(|(id, _, _)| *id == semantic)
        .map(|(_, n, _)| *n)
}

/// LiDiff's static-map filter: keeps `1 < label < 252`, dropping unlabeled, outliers and every
/// moving class.
pub fn is_static_labelled(semantic: u16) -> bool {
    semantic > 1 && semantic < 252
}

/// An intensity ramp (dark blue → yellow) for scans without labels, so viewers that only colour by
/// `red/green/blue` (rerun) still show structure.
pub fn intensity_color(intensity: f32) -> [u8; 3] {
    ramp(intensity.clamp(0.0, 1.0))
}

/// A perceptual-ish ramp over `v ∈ [0, 1]` (viridis endpoints and midpoint, linearly blended).
pub fn ramp(v: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 3] = [
        [68.0, 1.0, 84.0],
        [33.0, 145.0, 140.0],
        [253.0, 231.0, 37.0],
    ];
    let v = if v.is_finite() {
        v.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (a, b, f) = if v < 0.5 {
        (STOPS[0], STOPS[1], v * 2.0)
    } else {
        (STOPS[1], STOPS[2], (v - 0.5) * 2.0)
    };
    [
        (a[0] + (b[0] - a[0]) * f) as u8,
        (a[1] + (b[1] - a[1]) * f) as u8,
        (a[2] + (b[2] - a[2]) * f) as u8,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_matches_the_devkit_file() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../shared/data/semantickitti-colors.tsv"
        );
        let Ok(text) = std::fs::read_to_string(path) else {
            eprintln!("skipping: {path} not present");
            return;
        };
        let rows: Vec<_> = text
            .lines()
            .skip(1)
            .filter(|l| !l.trim().is_empty())
            .collect();
        assert_eq!(rows.len(), CLASSES.len());
        for row in rows {
            let cols: Vec<&str> = row.split('\t').collect();
            let id: u16 = cols[0].parse().unwrap();
            assert_eq!(name(id), Some(cols[1]));
            let rgb: [u8; 3] = [
                cols[2].parse().unwrap(),
                cols[3].parse().unwrap(),
                cols[4].parse().unwrap(),
            ];
            assert_eq!(color(id), rgb, "colour of {id}");
        }
    }

    #[test]
    fn split_of_raw_labels() {
        let raw = (7u32 << 16) | 252;
        assert_eq!(semantic(raw), 252);
        assert_eq!(instance(raw), 7);
        assert!(!is_static_labelled(252) && is_static_labelled(40) && !is_static_labelled(1));
    }
}
