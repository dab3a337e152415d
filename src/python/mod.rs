//! Python bindings (`import lidar_mcap`), built with maturin behind the `python` feature. Thin
//! wrappers: numpy in and out, the GIL released during heavy work, library errors raised as
//! `lidar_mcap.LidarMcapError` (a `ValueError`) with the CLI's messages.

use std::path::PathBuf;
use std::sync::Mutex;

use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray1, PyArray2};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::dataset::{FrameRange, Kitti360Sequence, ReadOptions, SemanticKittiSequence, Sequence};
use crate::mcap_io::pairing::{PosedScan, ScanPairer};
use crate::mcap_io::topics::SCAN_POINTS;
use crate::mcap_io::{McapInput, McapOptions};

mod complete;

create_exception!(
    lidar_mcap,
    LidarMcapError,
    PyValueError,
    "An error from the lidar-mcap core."
);

fn py_err(e: crate::Error) -> PyErr {
    LidarMcapError::new_err(e.to_string())
}

/// The most points exact EMD matches: its cost matrix holds n² f64 (2 GiB at 16384) and the
/// assignment takes O(n³); the CLI's `--emd-points` has the same bound.
const MAX_EMD_POINTS: usize = 16384;

/// `value` if it lies in `low..=high`, else a ValueError naming the argument and its range (a
/// NaN is outside every range), so no value the code cannot honour is taken silently.
fn in_range<T: PartialOrd + std::fmt::Display + Copy>(
    name: &str,
    value: T,
    low: T,
    high: T,
) -> PyResult<T> {
    if value >= low && value <= high {
        Ok(value)
    } else {
        Err(PyValueError::new_err(format!(
            "{name}={value} is outside its range {low}..={high}"
        )))
    }
}

/// A float that must be above 0 and at most `high`.
fn positive(name: &str, value: f32, high: f32) -> PyResult<f32> {
    if value > 0.0 && value <= high {
        Ok(value)
    } else {
        Err(PyValueError::new_err(format!(
            "{name}={value} must be above 0 and at most {high}"
        )))
    }
}

fn frames(range: Option<&str>) -> PyResult<FrameRange> {
    range
        .map(|r| r.parse::<FrameRange>().map_err(py_err))
        .transpose()
        .map(Option::unwrap_or_default)
}

/// One scan read from an MCAP file.
#[pyclass(frozen, module = "lidar_mcap")]
pub struct Scan {
    /// Nanoseconds since the Unix epoch (the PointCloud's timestamp).
    #[pyo3(get)]
    timestamp_ns: u64,
    /// float32 array (N, 3), sensor frame, metres.
    #[pyo3(get)]
    points: Py<PyArray2<f32>>,
    /// float32 array (N,), or None.
    #[pyo3(get)]
    intensity: Option<Py<PyArray1<f32>>>,
    /// uint16 array (N,) of semantic labels, or None.
    #[pyo3(get)]
    labels: Option<Py<PyArray1<u16>>>,
    /// float64 array (4, 4): world_from_lidar.
    #[pyo3(get)]
    pose: Py<PyArray2<f64>>,
    /// The cloud's frame (`velodyne`, or a ROS 2 cloud's `header.frame_id`).
    #[pyo3(get)]
    frame_id: String,
    /// The frame `pose` maps into (`world`, or the fixed frame of a ROS 2 log's tf2 tree).
    #[pyo3(get)]
    world_frame: String,
}

#[pymethods]
impl Scan {
    fn __repr__(&self, py: Python<'_>) -> String {
        format!(
            "Scan(timestamp_ns={}, points={})",
            self.timestamp_ns,
            self.points.bind(py).len().unwrap_or(0)
        )
    }
}

fn to_python(py: Python<'_>, scan: PosedScan) -> PyResult<Scan> {
    let n = scan.cloud.points.len();
    let flat: Vec<f32> = scan.cloud.points.iter().flatten().copied().collect();
    let points =
        Array2::from_shape_vec((n, 3), flat).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let mut pose = Array2::<f64>::zeros((4, 4));
    for r in 0..4 {
        for c in 0..4 {
            pose[(r, c)] = scan.world_from_lidar.matrix[(r, c)];
        }
    }
    Ok(Scan {
        timestamp_ns: scan.timestamp_nanos,
        points: points.into_pyarray(py).unbind(),
        intensity: scan
            .cloud
            .intensity
            .map(|v| Array1::from(v).into_pyarray(py).unbind()),
        labels: scan.cloud.labels.map(|v| {
            Array1::from_iter(v.into_iter().map(crate::labels::semantic))
                .into_pyarray(py)
                .unbind()
        }),
        pose: pose.into_pyarray(py).unbind(),
        frame_id: scan.frame_id,
        world_frame: scan.world_frame,
    })
}

struct ScanReader {
    input: McapInput<std::fs::File>,
    pairer: ScanPairer,
    done: bool,
}

impl ScanReader {
    fn next_scan(&mut self) -> crate::Result<Option<PosedScan>> {
        if self.done {
            return Ok(None);
        }
        while let Some(event) = self.input.next_event() {
            if let Some(scan) = self.pairer.offer(&event?)? {
                return Ok(Some(scan));
            }
        }
        self.done = true;
        self.pairer.finish()?;
        Ok(None)
    }
}

/// Iterator over the scans of an MCAP file, streaming: one scan in memory at a time.
#[pyclass(module = "lidar_mcap")]
pub struct ScanIterator {
    reader: Mutex<ScanReader>,
}

#[pymethods]
impl ScanIterator {
    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    fn __next__(&self, py: Python<'_>) -> PyResult<Option<Scan>> {
        let next = py.detach(|| {
            let mut reader = self
                .reader
                .lock()
                .map_err(|_| crate::Error::invalid("reader poisoned by an earlier error"))?;
            reader.next_scan()
        });
        match next.map_err(py_err)? {
            Some(scan) => Ok(Some(to_python(py, scan)?)),
            None => Ok(None),
        }
    }
}

/// Iterates over the scans of an MCAP file with their poses: foxglove.PointCloud with the
/// matching /tf transform, or ROS 2 PointCloud2 placed by the tf2 tree from `world_frame`
/// (default world, then map, then odom).
#[pyfunction]
#[pyo3(signature = (path, topic = SCAN_POINTS, world_frame = None))]
fn read_scans(path: PathBuf, topic: &str, world_frame: Option<&str>) -> PyResult<ScanIterator> {
    let pairer = crate::stages::StageInput::open(&path)
        .and_then(|input| input.scan_pairer(topic, world_frame))
        .map_err(py_err)?;
    let input = McapInput::open(&path).map_err(py_err)?;
    Ok(ScanIterator {
        reader: Mutex::new(ScanReader {
            input,
            pairer,
            done: false,
        }),
    })
}

/// The body of both `ingest_*` functions: opens the sequence with `open` and converts it to MCAP
/// at `out`, both with the GIL released; returns the ingest summary as a dict.
fn ingest_sequence<S: Sequence>(
    py: Python<'_>,
    out: PathBuf,
    open: impl FnOnce() -> crate::Result<S> + Send,
) -> PyResult<Py<PyAny>> {
    let summary = py
        .detach(|| {
            let sequence = open()?;
            crate::stages::ingest::ingest(&sequence, &out, &McapOptions::default(), &mut |_, _| {})
        })
        .map_err(py_err)?;
    let json = serde_json::to_string(&summary).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let module = py.import("json")?;
    Ok(module.call_method1("loads", (json,))?.unbind())
}

/// Converts a SemanticKITTI sequence to MCAP; returns the summary as a dict.
#[pyfunction]
#[pyo3(signature = (root, sequence, out, frames = None, allow_missing_labels = false))]
fn ingest_semantickitti(
    py: Python<'_>,
    root: PathBuf,
    sequence: &str,
    out: PathBuf,
    frames: Option<&str>,
    allow_missing_labels: bool,
) -> PyResult<Py<PyAny>> {
    let options = ReadOptions {
        frames: self::frames(frames)?,
        allow_missing_labels,
        epoch_nanos: None,
    };
    ingest_sequence(py, out, || {
        SemanticKittiSequence::open(&root, sequence, &options)
    })
}

/// Converts a KITTI-360 sequence to MCAP; returns the summary as a dict.
#[pyfunction]
#[pyo3(signature = (root, sequence, out, frames = None))]
fn ingest_kitti360(
    py: Python<'_>,
    root: PathBuf,
    sequence: &str,
    out: PathBuf,
    frames: Option<&str>,
) -> PyResult<Py<PyAny>> {
    let options = ReadOptions {
        frames: self::frames(frames)?,
        ..Default::default()
    };
    ingest_sequence(py, out, || {
        Kitti360Sequence::open(&root, sequence, &options)
    })
}

/// Points from a float32 or float64 numpy array of shape (N, 3) or (N, 4) (x, y, z, intensity).
fn points_from(array: &Bound<'_, PyAny>, what: &str) -> PyResult<Vec<crate::geometry::Point>> {
    use numpy::PyReadonlyArray2;
    fn rows<T: Copy + Into<f64> + numpy::Element>(
        a: PyReadonlyArray2<'_, T>,
        what: &str,
    ) -> PyResult<Vec<crate::geometry::Point>> {
        let view = a.as_array();
        if view.ncols() != 3 && view.ncols() != 4 {
            return Err(PyValueError::new_err(format!(
                "{what}: expected an (N, 3) or (N, 4) array, got (N, {})",
                view.ncols()
            )));
        }
        Ok(view
            .rows()
            .into_iter()
            .map(|r| [r[0].into() as f32, r[1].into() as f32, r[2].into() as f32])
            .collect())
    }
    if let Ok(a) = array.extract::<PyReadonlyArray2<'_, f32>>() {
        return rows(a, what);
    }
    if let Ok(a) = array.extract::<PyReadonlyArray2<'_, f64>>() {
        return rows(a, what);
    }
    Err(PyValueError::new_err(format!(
        "{what}: expected a float32 or float64 numpy array of shape (N, 3) or (N, 4)"
    )))
}

/// Chamfer distance `(mean NN pred→gt + mean NN gt→pred) / 2`, metres.
#[pyfunction]
fn chamfer(py: Python<'_>, a: &Bound<'_, PyAny>, b: &Bound<'_, PyAny>) -> PyResult<f64> {
    let (a, b) = (points_from(a, "a")?, points_from(b, "b")?);
    py.detach(|| crate::metrics::chamfer(&a, &b))
        .map_err(py_err)
}

/// Jensen-Shannon distance of the bird's-eye-view occupancy histograms (0.5 m bins over ±50 m).
#[pyfunction]
fn jsd_bev(py: Python<'_>, a: &Bound<'_, PyAny>, b: &Bound<'_, PyAny>) -> PyResult<f64> {
    let (a, b) = (points_from(a, "a")?, points_from(b, "b")?);
    py.detach(|| crate::metrics::jsd_bev(&a, &b))
        .map_err(py_err)
}

/// The 3-D histogram variant of `jsd_bev`.
#[pyfunction]
fn jsd_3d(py: Python<'_>, a: &Bound<'_, PyAny>, b: &Bound<'_, PyAny>) -> PyResult<f64> {
    let (a, b) = (points_from(a, "a")?, points_from(b, "b")?);
    py.detach(|| crate::metrics::jsd_3d(&a, &b)).map_err(py_err)
}

/// Earth mover's distance between seeded random subsamples of `points` points per cloud.
#[pyfunction]
#[pyo3(signature = (a, b, points = crate::metrics::DEFAULT_EMD_POINTS, seed = 0, approximate = false))]
fn emd(
    py: Python<'_>,
    a: &Bound<'_, PyAny>,
    b: &Bound<'_, PyAny>,
    points: usize,
    seed: u64,
    approximate: bool,
) -> PyResult<f64> {
    let points = in_range("points", points, 1, MAX_EMD_POINTS)?;
    let (a, b) = (points_from(a, "a")?, points_from(b, "b")?);
    py.detach(|| {
        if approximate {
            crate::metrics::emd_approximate(&a, &b, points, seed)
        } else {
            crate::metrics::emd(&a, &b, points, seed)
        }
    })
    .map_err(py_err)
}

/// Voxel IoU of prediction `a` against ground truth `b` at `voxel` metres over ±`range`.
#[pyfunction]
#[pyo3(signature = (a, b, voxel, range = 50.0))]
fn iou(
    py: Python<'_>,
    a: &Bound<'_, PyAny>,
    b: &Bound<'_, PyAny>,
    voxel: f32,
    range: f32,
) -> PyResult<f64> {
    // Coordinates are within ±100 km (the readers refuse others).
    let range = positive("range", range, 100_000.0)?;
    let voxel = positive("voxel", voxel, range)?;
    let (a, b) = (points_from(a, "a")?, points_from(b, "b")?);
    let counts = py
        .detach(|| crate::metrics::iou_counts(&a, &b, voxel, range))
        .map_err(py_err)?;
    counts.iou().ok_or_else(|| {
        LidarMcapError::new_err(format!(
            "IoU at {voxel} m is undefined: neither cloud has a point within ±{range} m"
        ))
    })
}

/// Every metric of one frame (prediction, ground truth) as a dict, like `lidar-mcap metrics --json`;
/// with the sensor's `scan`, also the unseen-region metrics of `lidar-mcap eval`.
#[pyfunction]
#[pyo3(signature = (prediction, ground_truth, emd_points = crate::metrics::DEFAULT_EMD_POINTS, emd_seed = 0, scan = None, unseen_distance = crate::metrics::DEFAULT_UNSEEN_DISTANCE))]
fn evaluate(
    py: Python<'_>,
    prediction: &Bound<'_, PyAny>,
    ground_truth: &Bound<'_, PyAny>,
    emd_points: usize,
    emd_seed: u64,
    scan: Option<&Bound<'_, PyAny>>,
    unseen_distance: f64,
) -> PyResult<Py<PyAny>> {
    let (a, b) = (
        points_from(prediction, "prediction")?,
        points_from(ground_truth, "ground_truth")?,
    );
    let scan = scan.map(|s| points_from(s, "scan")).transpose()?;
    let emd_points = in_range("emd_points", emd_points, 1, MAX_EMD_POINTS)?;
    if !(unseen_distance.is_finite() && unseen_distance > 0.0 && unseen_distance <= 50.0) {
        return Err(PyValueError::new_err(format!(
            "unseen_distance {unseen_distance} must be above 0 and at most 50"
        )));
    }
    let config = crate::metrics::MetricsConfig {
        emd_points,
        emd_seed,
        unseen_distance,
        ..Default::default()
    };
    let frame = py
        .detach(|| crate::metrics::evaluate_scan_seen_by(&a, &b, scan.as_deref(), &config))
        .map_err(py_err)?;
    let json = serde_json::Value::Object(frame.to_json()).to_string();
    Ok(py.import("json")?.call_method1("loads", (json,))?.unbind())
}

/// Adds every binding to the extension module (`lidar_mcap._native`, built by `python/`).
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    crate::model::keep_freed_memory();
    m.add("LidarMcapError", m.py().get_type::<LidarMcapError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<Scan>()?;
    m.add_class::<ScanIterator>()?;
    m.add_function(wrap_pyfunction!(read_scans, m)?)?;
    m.add_function(wrap_pyfunction!(ingest_semantickitti, m)?)?;
    m.add_function(wrap_pyfunction!(ingest_kitti360, m)?)?;
    m.add_function(wrap_pyfunction!(complete::complete, m)?)?;
    for (name, f) in [
        ("chamfer", wrap_pyfunction!(chamfer, m)?),
        ("jsd_bev", wrap_pyfunction!(jsd_bev, m)?),
        ("jsd_3d", wrap_pyfunction!(jsd_3d, m)?),
        ("emd", wrap_pyfunction!(emd, m)?),
        ("iou", wrap_pyfunction!(iou, m)?),
        ("evaluate", wrap_pyfunction!(evaluate, m)?),
    ] {
        m.add(format!("metrics_{name}"), f)?;
    }
    Ok(())
}
