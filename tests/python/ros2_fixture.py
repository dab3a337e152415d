"""A ROS 2 bag (rosbag2, MCAP storage) of the shared real KITTI frames, written by an independent
writer: the `rosbags` library, with its own CDR serializer and message definitions.

Clouds are sensor_msgs/msg/PointCloud2 on /kitti/velodyne_points in the layout of the ROS
Velodyne driver (x, y, z, intensity FLOAT32, ring UINT16, time FLOAT32: 22-byte points), plus
label and instance UINT16 where SemanticKITTI has a label file. Poses are the tf2 chain
map -> base_link (on /tf, one per scan at the scan's stamp) -> velodyne (once, on /tf_static),
whose product is the LiDAR pose ingest computes: Tr^-1 P Tr, made rigid.

    python tests/python/ros2_fixture.py OUT_DIR [--big-endian] [--float64] [--nan-every K]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

# ingest's epoch: 2011-10-03 00:00:00 UTC, so stamps equal ingest's.
EPOCH_NS = 1_317_600_000_000_000_000
CLOUD_TOPIC = "/kitti/velodyne_points"
# The Velodyne mount on the KITTI car, roughly: base_link -> velodyne.
BASE_FROM_VELODYNE = np.array([[1, 0, 0, 0.81], [0, 1, 0, -0.32], [0, 0, 1, 1.73], [0, 0, 0, 1.0]])

# ROS PointField datatypes.
UINT16, FLOAT32, FLOAT64 = 4, 7, 8


def read_matrix(values: list[float]) -> np.ndarray:
    m = np.eye(4)
    m[:3, :4] = np.array(values, dtype=np.float64).reshape(3, 4)
    return m


def lidar_poses(sequence: Path) -> list[np.ndarray]:
    """world_from_lidar of each scan, Tr^-1 P Tr with the rotation made orthonormal (SVD)."""
    tr = None
    for line in (sequence / "calib.txt").read_text().splitlines():
        if line.startswith("Tr:"):
            tr = read_matrix([float(v) for v in line.split()[1:]])
    assert tr is not None
    poses = []
    for line in (sequence / "poses.txt").read_text().splitlines():
        if not line.strip():
            continue
        w = np.linalg.inv(tr) @ read_matrix([float(v) for v in line.split()]) @ tr
        u, _, vt = np.linalg.svd(w[:3, :3])
        w[:3, :3] = u @ vt
        poses.append(w)
    return poses


def stamp(ts, nanos: int):
    return ts.types["builtin_interfaces/msg/Time"](sec=nanos // 1_000_000_000, nanosec=nanos % 1_000_000_000)


def transform(ts, parent: str, child: str, nanos: int, m: np.ndarray):
    t = ts.types
    qx, qy, qz, qw = Rotation.from_matrix(m[:3, :3]).as_quat()
    return t["geometry_msgs/msg/TransformStamped"](
        header=t["std_msgs/msg/Header"](stamp=stamp(ts, nanos), frame_id=parent),
        child_frame_id=child,
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=m[0, 3], y=m[1, 3], z=m[2, 3]),
            rotation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        ),
    )


def cloud_message(ts, nanos: int, xyzi: np.ndarray, labels: np.ndarray | None, float64: bool,
                  big_endian: bool, nan_every: int):
    """A PointCloud2 of the scan in the driver's layout (FLOAT64 x, y, z with --float64)."""
    t = ts.types
    order = ">" if big_endian else "<"
    coord = "f8" if float64 else "f4"
    names = ["x", "y", "z", "intensity", "ring", "time"]
    formats = [order + coord] * 3 + [order + "f4", order + "u2", order + "f4"]
    if labels is not None:
        names += ["label", "instance"]
        formats += [order + "u2", order + "u2"]
    dtype = np.dtype({"names": names, "formats": formats})
    n = len(xyzi)
    points = xyzi[:, :3]
    if nan_every:
        # No-return points a driver leaves in an unorganised, not dense cloud.
        keep = np.arange(n + n // nan_every)
        is_nan = (keep % (nan_every + 1)) == nan_every
        rows = np.zeros(len(keep), dtype=dtype)
        src = np.nonzero(~is_nan)[0]
        for name, col in zip("xyz", points.T):
            rows[name][src] = col
            rows[name][is_nan] = np.nan
        rows["intensity"][src] = xyzi[:, 3]
        if labels is not None:
            rows["label"][src] = labels & 0xFFFF
            rows["instance"][src] = labels >> 16
    else:
        rows = np.zeros(n, dtype=dtype)
        for name, col in zip("xyz", points.T):
            rows[name] = col
        rows["intensity"] = xyzi[:, 3]
        if labels is not None:
            rows["label"] = labels & 0xFFFF
            rows["instance"] = labels >> 16
    rows["ring"] = np.arange(len(rows)) % 64
    rows["time"] = np.linspace(0.0, 0.1, len(rows), dtype=np.float32)
    fields = [
        t["sensor_msgs/msg/PointField"](name=name, offset=dtype.fields[name][1],
                                        datatype={"f4": FLOAT32, "f8": FLOAT64, "u2": UINT16}[dtype.fields[name][0].str[1:]],
                                        count=1)
        for name in names
    ]
    return t["sensor_msgs/msg/PointCloud2"](
        header=t["std_msgs/msg/Header"](stamp=stamp(ts, nanos), frame_id="velodyne"),
        height=1,
        width=len(rows),
        fields=fields,
        is_bigendian=big_endian,
        point_step=dtype.itemsize,
        row_step=dtype.itemsize * len(rows),
        data=np.frombuffer(rows.tobytes(), dtype=np.uint8),
        is_dense=not nan_every,
    )


def write_fixture(out_dir: Path, sequence: Path, big_endian: bool = False, float64: bool = False,
                  nan_every: int = 0) -> Path:
    """Writes the bag into out_dir (which must not exist); returns its .mcap file."""
    ts = get_typestore(Stores.ROS2_HUMBLE)
    poses = lidar_poses(sequence)
    times = [float(v) for v in (sequence / "times.txt").read_text().split()]
    scans = sorted((sequence / "velodyne").glob("*.bin"))
    velodyne_from_base = np.linalg.inv(BASE_FROM_VELODYNE)
    little = not big_endian
    with Writer(out_dir, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        tf_static = writer.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts)
        tf = writer.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=ts)
        clouds = writer.add_connection(CLOUD_TOPIC, "sensor_msgs/msg/PointCloud2", typestore=ts)
        tfm = ts.types["tf2_msgs/msg/TFMessage"]
        first = EPOCH_NS + round(times[0] * 1e9)
        static = tfm(transforms=[transform(ts, "base_link", "velodyne", first, BASE_FROM_VELODYNE)])
        writer.write(tf_static, first, bytes(ts.serialize_cdr(static, tfm.__msgtype__, little_endian=little)))
        for path in scans:
            frame = int(path.stem)
            nanos = EPOCH_NS + round(times[frame] * 1e9)
            xyzi = np.fromfile(path, dtype="<f4").reshape(-1, 4)
            label_path = sequence / "labels" / f"{path.stem}.label"
            labels = np.fromfile(label_path, dtype="<u4") if label_path.exists() else None
            msg = cloud_message(ts, nanos, xyzi, labels, float64, big_endian, nan_every)
            # The driver publishes the cloud after the sweep; odometry comes a little later.
            writer.write(clouds, nanos + 1_000_000,
                         bytes(ts.serialize_cdr(msg, msg.__msgtype__, little_endian=little)))
            odom = tfm(transforms=[transform(ts, "map", "base_link", nanos, poses[frame] @ velodyne_from_base)])
            writer.write(tf, nanos + 2_000_000, bytes(ts.serialize_cdr(odom, tfm.__msgtype__, little_endian=little)))
    (mcap,) = out_dir.glob("*.mcap")
    return mcap


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out_dir", type=Path)
    p.add_argument("--sequence", type=Path,
                   default=Path(__file__).resolve().parents[3] / "shared/data/semantickitti-real/sequences/00")
    p.add_argument("--big-endian", action="store_true")
    p.add_argument("--float64", action="store_true")
    p.add_argument("--nan-every", type=int, default=0, help="insert a NaN point after every K points")
    a = p.parse_args()
    print(write_fixture(a.out_dir, a.sequence, a.big_endian, a.float64, a.nan_every))


if __name__ == "__main__":
    main()
