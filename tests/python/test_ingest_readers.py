"""Ingest output read back by independent readers: Python mcap (CRCs validated) with the Foxglove
protobuf classes, numpy's own reading of the .bin/.label files, and rerun's MCAP importer."""

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from mcap.reader import make_reader

from conftest import rerun_verifies

SEQ = "sequences/00"


def read_messages(path):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        return [(ch.topic, sch.name, msg) for sch, ch, msg in reader.iter_messages(log_time_order=False)]


def lidar_poses(seqdir):
    tr = np.eye(4)
    for line in open(seqdir / "calib.txt"):
        if line.startswith("Tr:"):
            tr[:3, :4] = np.array(line.split()[1:], dtype=np.float64).reshape(3, 4)
    poses = []
    for line in open(seqdir / "poses.txt"):
        p = np.eye(4)
        p[:3, :4] = np.array(line.split(), dtype=np.float64).reshape(3, 4)
        poses.append(np.linalg.inv(tr) @ p @ tr)
    return poses


def structured(cloud):
    types = {7: "<f4", 3: "<u2", 1: "u1"}
    dtype = np.dtype({
        "names": [f.name for f in cloud.fields],
        "formats": [types[f.type] for f in cloud.fields],
        "offsets": [f.offset for f in cloud.fields],
        "itemsize": cloud.point_stride,
    })
    return np.frombuffer(cloud.data, dtype=dtype)


def test_python_mcap_reads_everything_with_crcs(real_mcap, real_root):
    msgs = read_messages(real_mcap)
    clouds = [m for t, s, m in msgs if t == "/velodyne/points"]
    tfs = [m for t, s, m in msgs if t == "/tf"]
    assert len(clouds) == 6 and len(tfs) == 6
    assert {s for t, s, m in msgs} == {"foxglove.PointCloud", "foxglove.FrameTransform"}
    poses = lidar_poses(real_root / SEQ)
    for i, (cm, tm) in enumerate(zip(clouds, tfs)):
        cloud = PointCloud()
        cloud.ParseFromString(cm.data)
        pts = structured(cloud)
        raw = np.fromfile(real_root / SEQ / f"velodyne/{i:06d}.bin", dtype="<f4").reshape(-1, 4)
        assert len(pts) == len(raw)
        for k, name in enumerate("x y z intensity".split()):
            np.testing.assert_array_equal(pts[name], raw[:, k])
        if i == 0:
            lab = np.fromfile(real_root / SEQ / "labels/000000.label", dtype="<u4")
            np.testing.assert_array_equal(pts["label"], lab & 0xFFFF)
            np.testing.assert_array_equal(pts["instance"], lab >> 16)
        assert cloud.frame_id == "velodyne"
        assert cloud.pose.HasField("position")
        tf = FrameTransform()
        tf.ParseFromString(tm.data)
        assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "velodyne")
        t = np.array([tf.translation.x, tf.translation.y, tf.translation.z])
        np.testing.assert_allclose(t, poses[i][:3, 3], atol=1e-9)
        assert tm.log_time == cm.log_time == tf.timestamp.ToNanoseconds() == cloud.timestamp.ToNanoseconds()


def test_rerun_converts_and_verifies(real_mcap, tmp_path):
    rrd = rerun_verifies(real_mcap, tmp_path / "real.rrd")
    assert rrd.stat().st_size > 1_000_000
