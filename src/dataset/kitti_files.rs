//! The binary and text formats the KITTI family shares: float32 x,y,z,reflectance scans, uint32
//! label files, and whitespace-separated matrices.

use std::path::{Path, PathBuf};

use crate::cloud::Cloud;
use crate::error::{Error, Result};
use crate::geometry::Pose;

/// Reads a `.bin` scan: little-endian float32 `x, y, z, reflectance` per point.
pub fn read_scan_bin(path: &Path) -> Result<Cloud> {
    let bytes = crate::input::read(path, crate::input::MAX_SCAN_BYTES, "scan")?;
    decode_scan_bin(path, &bytes)
}

/// [`read_scan_bin`] of bytes already read; `path` names the file in errors.
pub fn decode_scan_bin(path: &Path, bytes: &[u8]) -> Result<Cloud> {
    if !bytes.len().is_multiple_of(16) {
        return Err(Error::format(
            path,
            format!(
                "{} bytes is not a multiple of 16 (float32 x, y, z, reflectance per point)",
                bytes.len()
            ),
        ));
    }
    let n = bytes.len() / 16;
    let mut points = Vec::with_capacity(n);
    let mut intensity = Vec::with_capacity(n);
    for (i, rec) in bytes.chunks_exact(16).enumerate() {
        let f = |k: usize| {
            f32::from_le_bytes([rec[4 * k], rec[4 * k + 1], rec[4 * k + 2], rec[4 * k + 3]])
        };
        let p = [f(0), f(1), f(2)];
        let r = f(3);
        if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite() && r.is_finite()) {
            return Err(Error::format(
                path,
                format!(
                    "point {i} has a non-finite value ({}, {}, {}, {})",
                    p[0], p[1], p[2], r
                ),
            ));
        }
        // Finite by now, so only the bound can fail.
        if crate::geometry::first_bad_point(std::slice::from_ref(&p)).is_some() {
            return Err(Error::format(
                path,
                format!(
                    "point {i} is ({}, {}, {}): beyond ±{} m, not a LiDAR measurement",
                    p[0],
                    p[1],
                    p[2],
                    crate::geometry::MAX_COORDINATE_M
                ),
            ));
        }
        points.push(p);
        intensity.push(r);
    }
    Ok(Cloud {
        points,
        intensity: Some(intensity),
        labels: None,
    })
}

/// Reads a `.label` file (uint32 per point) and checks it has one entry per scan point.
pub fn read_labels(path: &Path, expected_points: usize) -> Result<Vec<u32>> {
    let bytes = crate::input::read(path, crate::input::MAX_SCAN_BYTES, "label file")?;
    decode_labels(path, &bytes, expected_points)
}

/// [`read_labels`] of bytes already read; `path` names the file in errors.
pub fn decode_labels(path: &Path, bytes: &[u8], expected_points: usize) -> Result<Vec<u32>> {
    if !bytes.len().is_multiple_of(4) {
        return Err(Error::format(
            path,
            format!(
                "{} bytes is not a multiple of 4 (uint32 per point)",
                bytes.len()
            ),
        ));
    }
    let labels: Vec<u32> = bytes
        .chunks_exact(4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    if labels.len() != expected_points {
        return Err(Error::format(
            path,
            format!(
                "{} labels, but the scan has {} points",
                labels.len(),
                expected_points
            ),
        ));
    }
    Ok(labels)
}

/// Parses `count` whitespace-separated finite numbers.
pub fn parse_numbers(path: &Path, line_no: usize, text: &str, count: usize) -> Result<Vec<f64>> {
    let values: Vec<&str> = text.split_whitespace().collect();
    if values.len() != count {
        return Err(Error::parse(
            path,
            line_no,
            format!("expected {count} numbers, found {}", values.len()),
        ));
    }
    values
        .iter()
        .map(|v| {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| Error::parse(path, line_no, format!("{v:?} is not a finite number")))
        })
        .collect()
}

/// A 3×4 row-major matrix as a pose.
pub fn pose_from_3x4(path: &Path, line_no: usize, text: &str) -> Result<Pose> {
    let v = parse_numbers(path, line_no, text, 12)?;
    let arr: [f64; 12] = v
        .try_into()
        .map_err(|_| Error::parse(path, line_no, "expected 12 numbers"))?;
    let pose = Pose::from_row_major_3x4(&arr);
    if pose.inverse().is_none() {
        return Err(Error::parse(path, line_no, "the matrix is singular"));
    }
    Ok(pose)
}

pub fn read_text(path: &Path) -> Result<String> {
    crate::input::read_text(path, "dataset text file")
}

pub fn require_dir(path: &Path, what: &str) -> Result<()> {
    if path.is_dir() {
        Ok(())
    } else {
        Err(Error::format(path, format!("missing {what} folder")))
    }
}

/// Files in `dir` with the given extension whose stem is a frame number, sorted by number.
/// The numbered `.bin` scans of `dir` within the selected frames, in frame order; an error
/// when none is.
pub fn selected_scans(dir: &Path, options: &super::ReadOptions) -> Result<Vec<(usize, PathBuf)>> {
    let all = numbered_files(dir, "bin")?;
    let count = all.len();
    let next = all.iter().map(|(f, _)| f + 1).max().unwrap_or(0);
    let selected: Vec<(usize, PathBuf)> = all
        .into_iter()
        .filter(|(f, _)| options.frames.contains(*f))
        .collect();
    if selected.is_empty() {
        return Err(Error::format(
            dir,
            format!("no .bin scans in frames {}", options.frames),
        ));
    }
    // A bounded range names every frame it wants: one that is not there is an error, never a
    // shorter sequence.
    if let Some(end) = options.frames.end {
        let present: std::collections::HashSet<usize> = selected.iter().map(|(f, _)| *f).collect();
        let inside: Vec<usize> = (options.frames.start..end.min(next))
            .filter(|f| !present.contains(f))
            .collect();
        if !inside.is_empty() {
            let names: Vec<String> = inside.iter().take(10).map(|f| f.to_string()).collect();
            return Err(Error::format(
                dir,
                format!(
                    "frames {} of --frames {} have no .bin file{}",
                    names.join(", "),
                    options.frames,
                    if inside.len() > 10 { " (and more)" } else { "" }
                ),
            ));
        }
        if end > next {
            return Err(Error::format(
                dir,
                format!(
                    "frames {}..{end} are past the last scan ({count} scans)",
                    next.max(options.frames.start)
                ),
            ));
        }
    }
    Ok(selected)
}

/// The non-blank `KEY: VALUES` lines of a calibration file as `(line number, key, values)`;
/// `form` shows the expected line in the error (`KEY: 12 numbers`).
pub fn keyed_lines<'a>(
    path: &Path,
    text: &'a str,
    form: &str,
) -> Result<Vec<(usize, &'a str, &'a str)>> {
    text.lines()
        .enumerate()
        .filter(|(_, line)| !line.trim().is_empty())
        .map(|(i, line)| {
            let (key, rest) = line.split_once(':').ok_or_else(|| {
                Error::parse(path, i + 1, format!("expected \"{form}\", found {line:?}"))
            })?;
            Ok((i + 1, key.trim(), rest))
        })
        .collect()
}

pub fn numbered_files(dir: &Path, extension: &str) -> Result<Vec<(usize, PathBuf)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let path = entry.path();
        if path.extension().and_then(|e| e.to_str()) != Some(extension) {
            continue;
        }
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        let frame: usize = stem.parse().map_err(|_| {
            Error::format(
                &path,
                format!("file name is not a frame number followed by .{extension}"),
            )
        })?;
        out.push((frame, path));
    }
    out.sort();
    if let Some(w) = out.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(Error::format(
            &w[1].1,
            format!("frame {} appears twice (as {})", w[0].0, w[0].1.display()),
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_sizes_and_nans() {
        let p = Path::new("000123.bin");
        let err = decode_scan_bin(p, &[0u8; 17]).unwrap_err().to_string();
        assert_eq!(
            err,
            "000123.bin: 17 bytes is not a multiple of 16 (float32 x, y, z, reflectance per point)"
        );
        let mut bytes = vec![0u8; 32];
        bytes[16..20].copy_from_slice(&f32::NAN.to_le_bytes());
        let err = decode_scan_bin(p, &bytes).unwrap_err().to_string();
        assert!(err.contains("point 1 has a non-finite value"), "{err}");
    }

    #[test]
    fn parses_matrices_with_line_numbers() {
        let p = Path::new("poses.txt");
        assert!(pose_from_3x4(p, 3, "1 0 0 0 0 1 0 0 0 0 1 0").is_ok());
        let err = pose_from_3x4(p, 3, "1 0 0 0 0 1 0 0 0 0 1")
            .unwrap_err()
            .to_string();
        assert_eq!(err, "poses.txt:3: expected 12 numbers, found 11");
        let err = pose_from_3x4(p, 4, "1 0 0 x 0 1 0 0 0 0 1 0")
            .unwrap_err()
            .to_string();
        assert!(err.contains("\"x\" is not a finite number"));
    }
}
