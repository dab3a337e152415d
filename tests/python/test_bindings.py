"""`import lidar_mcap`: numpy arrays equal numpy's own reading of the files; errors are exceptions
with the CLI's messages."""
import re

import numpy as np
from scipy.spatial import cKDTree
import pytest

import lidar_mcap

SEQ = "sequences/00"


def test_read_scans_matches_numpy(real_mcap, real_root):
    scans = list(lidar_mcap.read_scans(str(real_mcap)))
    assert len(scans) == 6
    for i, scan in enumerate(scans):
        raw = np.fromfile(real_root / SEQ / f"velodyne/{i:06d}.bin", dtype="<f4").reshape(-1, 4)
        assert scan.points.dtype == np.float32 and scan.points.shape == (len(raw), 3)
        np.testing.assert_array_equal(scan.points, raw[:, :3])
        np.testing.assert_array_equal(scan.intensity, raw[:, 3])
        assert scan.pose.shape == (4, 4) and scan.pose.dtype == np.float64
        if i == 0:
            lab = np.fromfile(real_root / SEQ / "labels/000000.label", dtype="<u4")
            assert scan.labels.dtype == np.uint16
            np.testing.assert_array_equal(scan.labels, (lab & 0xFFFF).astype(np.uint16))
        else:
            assert scan.labels is None
    assert scans[1].timestamp_ns - scans[0].timestamp_ns == 103_735_900


def test_ingest_from_python_and_errors(real_root, tmp_path):
    out = tmp_path / "py.mcap"
    summary = lidar_mcap.ingest_semantickitti(str(real_root), "00", str(out), frames="0..2", allow_missing_labels=True)
    assert summary["scans"] == 2 and out.exists()
    with pytest.raises(lidar_mcap.LidarMcapError, match="have no label file"):
        lidar_mcap.ingest_semantickitti(str(real_root), "00", str(tmp_path / "x.mcap"))
    assert not (tmp_path / "x.mcap").exists()
    with pytest.raises(lidar_mcap.LidarMcapError, match="No such file"):
        list(lidar_mcap.read_scans(str(tmp_path / "missing.mcap")))


def test_metrics_equal_the_cli(real_root, tmp_path):
    import json

    from conftest import run

    a = np.fromfile(real_root / SEQ / "velodyne/000000.bin", dtype="<f4").reshape(-1, 4)[::7]
    b = np.fromfile(real_root / SEQ / "velodyne/000001.bin", dtype="<f4").reshape(-1, 4)[::5]
    pa, pb = tmp_path / "a.bin", tmp_path / "b.bin"
    a.tofile(pa)
    b.tofile(pb)
    cli = json.loads(run("metrics", pa, pb, "--json", "--emd-points", "512").stdout)
    py = lidar_mcap.metrics.evaluate(a, b, emd_points=512)
    assert py == cli
    assert lidar_mcap.metrics.chamfer(a, b) == cli["cd"]
    assert lidar_mcap.metrics.chamfer(a[:, :3].astype(np.float64), b[:, :3]) == cli["cd"]
    assert lidar_mcap.metrics.jsd_bev(a, b) == cli["jsd_bev"]
    assert lidar_mcap.metrics.jsd_3d(a, b) == cli["jsd_3d"]
    assert lidar_mcap.metrics.emd(a, b, points=512) == cli["emd"]
    assert lidar_mcap.metrics.iou(a, b, 0.2) == cli["iou_0.2"]
    with pytest.raises(lidar_mcap.LidarMcapError, match="empty"):
        lidar_mcap.metrics.chamfer(a[:0], b)
    with pytest.raises(ValueError, match=r"\(N, 3\) or \(N, 4\)"):
        lidar_mcap.metrics.chamfer(a[:, :2], b)


def test_complete_with_the_embedded_model(real_root):
    raw = np.fromfile(real_root / SEQ / "velodyne/000000.bin", dtype="<f4").reshape(-1, 4)
    a = lidar_mcap.complete(raw, steps=1, seed=3, cfg=1.0, refine=False, samples=1)
    b = lidar_mcap.complete(raw[:, :3], steps=1, seed=3, cfg=1.0, refine=False, samples=1)
    assert a.dtype == np.float32 and a.shape == (25000, 3)
    np.testing.assert_array_equal(a, b)
    # The embedded student pools 2 samples by default; the first is the single sample.
    pooled = lidar_mcap.complete(raw, steps=1, seed=3, cfg=1.0, refine=False)
    assert pooled.shape == (50000, 3)
    np.testing.assert_array_equal(pooled[:25000], a)
    assert not np.array_equal(pooled[25000:], a)
    assert np.abs(a).max() < 60, "completion stays near the 50 m scene"
    # The default refines the scan's own points (25,000 farthest-point samples) and the
    # diffusion's points off the scan: 6 children each, so more than 150,000 points; the
    # scan's own points (its crop) follow them.
    # Surface projection (on by default) moves the refined points; the comparisons of point
    # sets below turn it off, and its own checks follow them.
    # The occupancy stage (on by default) appends its points last; these comparisons leave it
    # out, and its own check follows them.
    plain = dict(steps=1, seed=3, cfg=1.0, surface_cell=None, occupancy=False)
    refined = lidar_mcap.complete(raw, scan_points=False, free_space_margin=None, **plain)
    assert refined.dtype == np.float32 and refined.shape[0] % 6 == 0
    assert refined.shape[0] > 150000
    # Carving removes refined points, and only removes: the carved scene is a subset, in order.
    carved = lidar_mcap.complete(raw, scan_points=False, **plain)
    assert 0 < len(refined) - len(carved) < len(refined) // 4
    kept = {tuple(p) for p in refined.tolist()}
    assert all(tuple(p) in kept for p in carved.tolist())
    refined = carved
    full = lidar_mcap.complete(raw, **plain)
    np.testing.assert_array_equal(full[: len(refined)], refined)
    x, y, z = raw[:, 0], raw[:, 1], raw[:, 2]
    r2 = (x * x + y * y) + z * z  # float32, as the refiner's crop computes it
    crop = raw[(r2 > np.float32(3.5) ** 2) & (r2 < np.float32(2500)) & (z > -4), :3]
    np.testing.assert_array_equal(full[len(refined):], crop)
    np.testing.assert_array_equal(full, lidar_mcap.complete(raw, **plain))
    # Projected (the default): the same points, most of the refined ones moved, less than the
    # 0.3 m limit each, the scan's own points not at all; deterministic.
    projected = lidar_mcap.complete(raw, steps=1, seed=3, cfg=1.0, occupancy=False)
    assert projected.shape == full.shape
    np.testing.assert_array_equal(projected[len(refined):], crop)
    shift = np.linalg.norm(projected[: len(refined)] - refined, axis=1)
    assert (shift > 0).mean() > 0.5 and shift.max() < 0.3
    np.testing.assert_array_equal(
        projected, lidar_mcap.complete(raw, steps=1, seed=3, cfg=1.0, occupancy=False)
    )
    # The default's occupancy stage first removes (the prune) some of those points, keeping
    # the order of the rest, each removed one more than the embedded network's 0.2 m from the
    # scan; then it appends its fill, each point more than the 0.5 m clearance from every kept
    # one; deterministic.
    default = lidar_mcap.complete(raw, steps=1, seed=3, cfg=1.0)
    kept, removed, j = [], [], 0
    for p in projected:
        if j < len(default) and np.array_equal(default[j], p):
            kept.append(p)
            j += 1
        else:
            removed.append(p)
    kept, added = np.array(kept), default[j:]
    assert len(added) > 0 and len(kept) > len(projected) // 2
    scan_tree = cKDTree(raw[:, :3].astype(np.float64))
    assert len(removed) > 0, "the prune removes points off a real scan"
    far, _ = scan_tree.query(np.array(removed, dtype=np.float64))
    assert (far > 0.2 - 1e-6).all()
    nearest, _ = cKDTree(kept.astype(np.float64)).query(added.astype(np.float64))
    assert (nearest > 0.5).all()
    np.testing.assert_array_equal(default, lidar_mcap.complete(raw, steps=1, seed=3, cfg=1.0))
    for bad in (0.0, -1.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match="surface_cell"):
            lidar_mcap.complete(raw, steps=1, surface_cell=bad)
    # Without diffusion: the refiner on the scan's own points, each child within the refiner's
    # 1 m tanh bound (per axis) of a scan point.
    baseline = lidar_mcap.complete(
        raw, seed=3, diffusion=False, scan_points=False, free_space_margin=None, surface_cell=None
    )
    assert baseline.shape == (150000, 3)
    with_scan = lidar_mcap.complete(
        raw, seed=3, diffusion=False, free_space_margin=None, surface_cell=None
    )
    np.testing.assert_array_equal(with_scan[:150000], baseline)
    assert len(with_scan) > 150000, "the scan's own points follow the refined ones"
    distances, _ = cKDTree(raw[:, :3]).query(baseline)
    assert distances.max() <= 3**0.5 + 1e-5
    with pytest.raises(ValueError, match="diffusion=False"):
        lidar_mcap.complete(raw, steps=1, diffusion=False)
    with pytest.raises(ValueError, match="diffusion=False"):
        lidar_mcap.complete(raw, samples=2, diffusion=False)
    with pytest.raises(ValueError, match="samples"):
        lidar_mcap.complete(raw, samples=0)
    # Filling only near the scan: fewer points refined than the default's.
    near = lidar_mcap.complete(raw, steps=1, seed=3, cfg=1.0, fill_max_distance=0.3)
    assert 0 < len(near) < len(full)
    with pytest.raises(ValueError, match="fill_max_distance"):
        lidar_mcap.complete(raw, steps=1, fill_max_distance=0.1)
    with pytest.raises(ValueError, match="diffusion=False"):
        lidar_mcap.complete(raw, fill_max_distance=0.5, diffusion=False)
    # Agreement of the samples: one point per voxel the samples agree on, so less fill than
    # every point of every sample, and less still when both must agree.
    once = lidar_mcap.complete(raw, steps=1, seed=3, cfg=1.0, agreement=1)
    both = lidar_mcap.complete(raw, steps=1, seed=3, cfg=1.0, agreement=2)
    assert 0 < len(both) < len(once) < len(full)
    np.testing.assert_array_equal(both, lidar_mcap.complete(raw, steps=1, seed=3, cfg=1.0, agreement=2))
    with pytest.raises(ValueError, match="agreement"):
        lidar_mcap.complete(raw, steps=1, samples=2, agreement=3)
    with pytest.raises(ValueError, match="1 to the 2 samples"):
        lidar_mcap.complete(raw, steps=1, agreement=3)
    for bad in (0.0, 0.005, 1.5, float("nan")):
        with pytest.raises(ValueError, match="agreement_voxel"):
            lidar_mcap.complete(raw, steps=1, agreement=2, agreement_voxel=bad)
    with pytest.raises(ValueError, match="agreement_voxel"):
        lidar_mcap.complete(raw, steps=1, agreement_voxel=0.2)
    with pytest.raises(ValueError, match="diffusion=False"):
        lidar_mcap.complete(raw, agreement=1, diffusion=False)
    with pytest.raises(ValueError, match="refine=False"):
        lidar_mcap.complete(raw, steps=1, agreement=1, refine=False)
    # One step at t = 999 is outside the embedded student's interval (t <= 375): unguided, the
    # same as cfg=1; "all" guides it.
    coarse = dict(steps=1, seed=3, refine=False, samples=1)
    np.testing.assert_array_equal(lidar_mcap.complete(raw, **coarse), a)
    guided = lidar_mcap.complete(raw, guidance_interval="all", **coarse)
    assert not np.array_equal(guided, a)
    with pytest.raises(ValueError, match="guidance_interval"):
        lidar_mcap.complete(raw, guidance_interval="375..=0", **coarse)
    with pytest.raises(ValueError, match="diffusion=False"):
        lidar_mcap.complete(raw, guidance_interval="all", diffusion=False)
    with pytest.raises(lidar_mcap.LidarMcapError, match="no points between"):
        lidar_mcap.complete(np.zeros((10, 3), dtype=np.float32), steps=1)


def test_unseen_metrics_equal_a_scipy_computation(real_root):
    scan = np.fromfile(real_root / SEQ / "velodyne/000000.bin", dtype="<f4").reshape(-1, 4)[:, :3]
    gt = np.fromfile(real_root / SEQ / "velodyne/000005.bin", dtype="<f4").reshape(-1, 4)[::4, :3]
    rng = np.random.default_rng(0)
    pred = np.concatenate([scan[::3], gt[::7] + rng.normal(0, 0.15, (len(gt[::7]), 3))]).astype(np.float32)
    got = lidar_mcap.metrics.evaluate(pred, gt, emd_points=64, scan=scan, unseen_distance=0.5)
    gt_scan, _ = cKDTree(scan).query(gt)
    pred_scan, _ = cKDTree(scan).query(pred)
    gt_pred, _ = cKDTree(pred).query(gt)
    pred_gt, _ = cKDTree(gt).query(pred)
    unseen = gt_scan >= 0.5
    off = pred_scan >= 0.5
    assert unseen.sum() > 100 and off.sum() > 100
    # Exact nearest neighbours on both sides; a point exactly at a threshold may round either way.
    one_gt, one_pred = 1.5 / unseen.sum(), 1.5 / off.sum()
    assert got["unseen_share"] == pytest.approx(unseen.mean(), abs=1.5 / len(gt))
    assert got["unseen_recall_0.2"] == pytest.approx((gt_pred[unseen] < 0.2).mean(), abs=one_gt)
    assert got["unseen_recall_0.5"] == pytest.approx((gt_pred[unseen] < 0.5).mean(), abs=one_gt)
    assert got["unseen_precision_0.2"] == pytest.approx((pred_gt[off] < 0.2).mean(), abs=one_pred)
    assert "unseen_share" not in lidar_mcap.metrics.evaluate(pred, gt, emd_points=64)


@pytest.mark.parametrize("call, says", [
    (lambda m, c: m.emd(c, c, points=0), "points=0 is outside its range 1..=16384"),
    (lambda m, c: m.emd(c, c, points=100000), "points=100000"),
    (lambda m, c: m.evaluate(c, c, emd_points=0), "emd_points=0"),
    (lambda m, c: m.evaluate(c, c, unseen_distance=float("nan")), "unseen_distance"),
    (lambda m, c: m.iou(c, c, voxel=0.0), "voxel=0"),
    (lambda m, c: m.iou(c, c, voxel=float("nan")), "voxel=NaN"),
    (lambda m, c: m.iou(c, c, voxel=0.5, range=-1.0), "range=-1"),
    (lambda m, c: m.iou(c, c, voxel=60.0, range=50.0), "voxel=60"),
])
def test_metric_arguments_outside_their_range_raise(call, says):
    import lidar_mcap.metrics as metrics
    cloud = np.random.default_rng(0).random((50, 3)).astype(np.float32)
    with pytest.raises(ValueError, match=re.escape(says)):
        call(metrics, cloud)


@pytest.mark.parametrize("kwargs, says", [
    (dict(steps=0), "steps=0"),
    (dict(steps=200000), "steps=200000"),
    (dict(cfg=-1.0), "cfg=-1"),
    (dict(cfg=float("inf")), "cfg=inf"),
])
def test_complete_arguments_outside_their_range_raise(kwargs, says):
    cloud = np.random.default_rng(0).random((50, 3)).astype(np.float32) * 20
    with pytest.raises(ValueError, match=re.escape(says)):
        lidar_mcap.complete(cloud, **kwargs)


def test_a_frames_range_that_does_not_parse_raises(real_root, tmp_path):
    with pytest.raises(lidar_mcap.LidarMcapError, match="frames|range"):
        lidar_mcap.ingest_semantickitti(real_root, "00", tmp_path / "x.mcap", frames="5..2")
    assert not (tmp_path / "x.mcap").exists()
