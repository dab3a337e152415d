"""Cross-check of `lidar-mcap metrics` against independent implementations.

The Rust metrics must agree, to 1e-6 relative, with the tools the reference evaluation uses,
applied to the same float32 coordinates converted to float64:

* CD and the precision/recall/F-score distances: Open3D `compute_point_cloud_distance`
  (LiDiff `utils/metrics.py`), with scipy `cKDTree` as a second opinion;
* JSD: scipy `jensenshannon` on numpy `histogramdd` histograms (LiDiff `histogram_metrics.py`);
* precision/recall/F-score areas: LiDiff's `PrecisionRecall` formula with
  `scipy.integrate.simpson`, divided by 100 (LiDiff prints percent);
* IoU: numpy voxel sets with a *metric* ±50 m range (the reference code's index-unit range is
  its known defect);
* EMD: scipy `linear_sum_assignment` on the full `cdist` matrix, for clouds of at most
  `--emd-points` points (the CLI then uses them whole).

Run with numpy, scipy, open3d and pytest installed (open3d needs Debian `libusb-1.0-0`):

    LIDAR_MCAP_BIN=target/release/lidar-mcap pytest tests/python/test_metrics_reference.py

The real scans come from `../shared/data/semantickitti-real` (or `$LIDAR_MCAP_SHARED/data/...`);
they are not in the repository (KITTI licence), and the tests that need them are skipped
without them.
"""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import simpson
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist, jensenshannon

try:
    import open3d as o3d
except Exception as error:  # noqa: BLE001 - the reason is reported by the test that needs it
    o3d = None
    OPEN3D_ERROR = repr(error)

REPO = Path(__file__).resolve().parents[2]
SHARED = Path(os.environ.get("LIDAR_MCAP_SHARED", REPO.parent / "shared"))
SCANS = SHARED / "data/semantickitti-real/sequences/00/velodyne"
RTOL = 1e-6


def binary():
    path = os.environ.get("LIDAR_MCAP_BIN") or str(REPO / "target/release/lidar-mcap")
    if not Path(path).exists():
        pytest.fail(f"lidar-mcap binary not found at {path}; set LIDAR_MCAP_BIN")
    return path


def write_bin(path, xyz):
    """A KITTI .bin: float32 x, y, z, intensity."""
    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    cloud = np.zeros((len(xyz), 4), dtype="<f4")
    cloud[:, :3] = xyz
    cloud[:, 3] = 0.5
    cloud.tofile(path)
    return path


def load_xyz(path):
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)[:, :3]


def run_metrics(tmp_path, pred, gt, *extra):
    a = write_bin(tmp_path / "pred.bin", pred)
    b = write_bin(tmp_path / "gt.bin", gt)
    done = subprocess.run(
        [binary(), "metrics", str(a), str(b), "--json", *extra],
        capture_output=True,
        text=True,
        timeout=600,
    )
    return done


def metrics(tmp_path, pred, gt, *extra):
    done = run_metrics(tmp_path, pred, gt, *extra)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


# --- independent reference implementations ---------------------------------------------------


def nn_distances(source, target):
    """For each point of `source`, the distance to the nearest point of `target` (Open3D)."""
    if o3d is None:
        pytest.fail(f"open3d does not import: {OPEN3D_ERROR}")
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source.astype(np.float64)))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target.astype(np.float64)))
    return np.asarray(src.compute_point_cloud_distance(dst))


def reference_cd(pred, gt):
    return (nn_distances(gt, pred).mean() + nn_distances(pred, gt).mean()) / 2


def histogram(points, bev):
    hist, _ = np.histogramdd(points.astype(np.float64), bins=200, range=[[-50.0, 50.0]] * 3)
    if bev:
        return np.clip(hist, 0.0, 1.0).sum(-1)
    return hist


def reference_jsd(pred, gt, bev):
    p = histogram(pred, bev)
    q = histogram(gt, bev)
    return jensenshannon((q / q.sum()).ravel(), (p / p.sum()).ravel())


def reference_precision_recall(pred, gt):
    """LiDiff's PrecisionRecall over linspace(0.05, 0.1, 100), areas normalised, in [0, 1]."""
    thresholds = np.linspace(0.05, 0.1, 100)
    d_pred = nn_distances(pred, gt)
    d_gt = nn_distances(gt, pred)
    pr, re, f1 = [], [], []
    for t in thresholds:
        p = 100 / len(d_pred) * np.count_nonzero(d_pred < t)
        r = 100 / len(d_gt) * np.count_nonzero(d_gt < t)
        pr.append(p)
        re.append(r)
        f1.append(0 if p == 0 or r == 0 else 2 * p * r / (p + r))
    dx = thresholds[1] - thresholds[0]
    perfect = simpson(np.ones_like(thresholds), dx=dx)
    return tuple(simpson(np.array(c), dx=dx) / perfect / 100 for c in (pr, re, f1))


def voxel_set(points, voxel):
    points = np.asarray(points, dtype=np.float32)
    inside = np.all(np.abs(points) <= np.float32(50.0), axis=1)
    keys = np.floor(points[inside] / np.float32(voxel)).astype(np.int64)
    return set(map(tuple, keys))


def reference_iou(pred, gt, voxel):
    p, g = voxel_set(pred, voxel), voxel_set(gt, voxel)
    return len(p & g) / len(p | g)


def reference_emd(pred, gt):
    """Optimal matching of the smaller cloud into the larger, mean distance."""
    a, b = (pred, gt) if len(pred) <= len(gt) else (gt, pred)
    cost = cdist(a.astype(np.float64), b.astype(np.float64))
    rows, cols = linear_sum_assignment(cost)
    assert len(rows) == len(a)
    return cost[rows, cols].mean()


def check_all(got, pred, gt):
    assert got["pred_points"] == len(pred) and got["gt_points"] == len(gt)
    assert got["cd"] == pytest.approx(reference_cd(pred, gt), rel=RTOL)
    assert got["jsd_bev"] == pytest.approx(reference_jsd(pred, gt, bev=True), rel=RTOL)
    assert got["jsd_3d"] == pytest.approx(reference_jsd(pred, gt, bev=False), rel=RTOL)
    precision, recall, fscore = reference_precision_recall(pred, gt)
    assert got["precision"] == pytest.approx(precision, rel=RTOL)
    assert got["recall"] == pytest.approx(recall, rel=RTOL)
    assert got["fscore"] == pytest.approx(fscore, rel=RTOL)
    for voxel in ("0.5", "0.2", "0.1"):
        assert got[f"iou_{voxel}"] == pytest.approx(reference_iou(pred, gt, float(voxel)), rel=RTOL)


# --- random clouds ---------------------------------------------------------------------------


def random_scene(rng, n, spread=40.0):
    """A flat-ish scene: dense near the origin, sparse far away, some points beyond ±50 m."""
    radius = spread * rng.random(n) ** 2 + 1.0
    angle = rng.uniform(0, 2 * np.pi, n)
    z = rng.normal(-1.5, 0.6, n)
    return np.column_stack([radius * np.cos(angle), radius * np.sin(angle), z]).astype(np.float32)


def test_random_clouds_of_very_different_sizes(tmp_path):
    rng = np.random.default_rng(42)
    gt = random_scene(rng, 30000)
    pred = random_scene(rng, 900, spread=60.0)
    # Far outliers: NN distances of tens of metres must be exact too.
    pred = np.vstack([pred, [[45.0, -48.0, 30.0], [-49.0, 49.0, -20.0]]]).astype(np.float32)
    got = metrics(tmp_path, pred, gt)
    check_all(got, pred, gt)
    # Each direction is divided by its own cloud's size: swapping roles changes nothing in CD
    # but swaps precision and recall.
    swapped = metrics(tmp_path, gt, pred)
    assert swapped["cd"] == pytest.approx(got["cd"], rel=1e-12)
    assert swapped["precision"] == pytest.approx(got["recall"], rel=1e-12)


def test_cd_agrees_with_ckdtree_as_well(tmp_path):
    rng = np.random.default_rng(3)
    pred = rng.uniform(-30, 30, (5000, 3)).astype(np.float32)
    gt = rng.uniform(-30, 30, (200, 3)).astype(np.float32)
    got = metrics(tmp_path, pred, gt)
    p64, g64 = pred.astype(np.float64), gt.astype(np.float64)
    want = (cKDTree(p64).query(g64)[0].mean() + cKDTree(g64).query(p64)[0].mean()) / 2
    assert got["cd"] == pytest.approx(want, rel=RTOL)


@pytest.mark.parametrize("sizes", [(300, 300), (250, 480), (480, 17)])
def test_emd_equals_an_exact_assignment(tmp_path, sizes):
    rng = np.random.default_rng(sizes[0] * 1000 + sizes[1])
    pred = random_scene(rng, sizes[0], spread=20.0)
    gt = random_scene(rng, sizes[1], spread=20.0)
    got = metrics(tmp_path, pred, gt, "--emd-points", "512", "--emd-seed", "7")
    assert got["emd"] == pytest.approx(reference_emd(pred, gt), rel=RTOL)


def test_emd_subsampling_is_seeded(tmp_path):
    rng = np.random.default_rng(11)
    pred = random_scene(rng, 3000)
    gt = random_scene(rng, 2000)
    first = metrics(tmp_path, pred, gt, "--emd-points", "200", "--emd-seed", "1")
    again = metrics(tmp_path, pred, gt, "--emd-points", "200", "--emd-seed", "1")
    other = metrics(tmp_path, pred, gt, "--emd-points", "200", "--emd-seed", "2")
    assert first["emd"] == again["emd"]
    assert first["emd"] != other["emd"]
    assert 0 < first["emd"] < 100


# --- real scans ------------------------------------------------------------------------------


def real_scans():
    if not (SCANS / "000000.bin").exists():
        pytest.skip(f"real scans not found under {SCANS} (set LIDAR_MCAP_SHARED)")
    return load_xyz(SCANS / "000000.bin"), load_xyz(SCANS / "000001.bin")


def test_real_consecutive_scans_match_the_reference_values(tmp_path):
    scan0, scan1 = real_scans()
    got = metrics(tmp_path, scan0, scan1)
    # Values of refbench/metrics_ref.py on these files (REFERENCE.md §6).
    assert got["cd"] == pytest.approx(0.188013624, rel=1e-8)
    assert got["jsd_bev"] == pytest.approx(0.494825, rel=1e-6)
    check_all(got, scan0, scan1)


def test_real_scan_shifted_and_subsampled(tmp_path):
    scan0, scan1 = real_scans()
    rng = np.random.default_rng(5)
    pred = scan0[rng.permutation(len(scan0))[:9000]] + np.float32([0.37, -0.21, 0.05])
    got = metrics(tmp_path, pred.astype(np.float32), scan1)
    check_all(got, pred.astype(np.float32), scan1)


def test_real_scan_emd_on_small_subsets(tmp_path):
    scan0, scan1 = real_scans()
    rng = np.random.default_rng(9)
    pred = scan0[rng.choice(len(scan0), 400, replace=False)]
    gt = scan1[rng.choice(len(scan1), 333, replace=False)] + np.float32([0.1, 0.0, 0.0])
    got = metrics(tmp_path, pred, gt.astype(np.float32), "--emd-points", "512")
    assert got["emd"] == pytest.approx(reference_emd(pred, gt.astype(np.float32)), rel=RTOL)


# --- edge cases: clear errors, never a silent zero ---------------------------------------------


def test_empty_cloud_is_an_error(tmp_path):
    done = run_metrics(tmp_path, np.zeros((0, 3)), np.ones((10, 3)))
    assert done.returncode != 0
    assert "empty" in done.stderr
    assert done.stdout.strip() == ""


def test_nan_point_is_an_error_naming_the_point(tmp_path):
    cloud = np.ones((10, 3), dtype=np.float32)
    bad = cloud.copy()
    bad[3, 1] = np.nan
    done = run_metrics(tmp_path, cloud, bad)
    assert done.returncode != 0
    assert "point 3" in done.stderr


def test_cloud_outside_the_histogram_cube_is_an_error(tmp_path):
    near = np.ones((10, 3), dtype=np.float32)
    far = near + np.float32([80.0, 0.0, 0.0])
    done = run_metrics(tmp_path, far, near)
    assert done.returncode != 0
    assert "50" in done.stderr
