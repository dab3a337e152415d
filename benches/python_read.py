#!/usr/bin/env python3
"""Reading every scan of an MCAP into numpy: `lidar_mcap.read_scans` vs the Python `mcap` reader +
Foxglove protobuf decoding + numpy, on the same file in the same run. Medians of --runs.
usage: PYTHONPATH=python python benches/python_read.py FILE.mcap [--runs 5]"""
import argparse
import json
import statistics
import time

import numpy as np
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from mcap.reader import make_reader

import lidar_mcap


def with_python_mcap(path):
    out = []
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=["/velodyne/points"]):
            cloud = PointCloud()
            cloud.ParseFromString(message.data)
            rows = np.frombuffer(cloud.data, dtype=np.uint8).reshape(-1, cloud.point_stride)
            out.append(np.frombuffer(rows[:, :12].tobytes(), dtype="<f4").reshape(-1, 3))
    return out


def with_lidar_mcap(path):
    return [scan.points for scan in lidar_mcap.read_scans(path)]


def timed(fn, path, runs):
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        clouds = fn(path)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, sum(len(c) for c in clouds)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("path")
    ap.add_argument("--runs", type=int, default=5)
    a = ap.parse_args()
    ours, ours_runs, n1 = timed(with_lidar_mcap, a.path, a.runs)
    ref, ref_runs, n2 = timed(with_python_mcap, a.path, a.runs)
    assert n1 == n2
    print(json.dumps({"points": n1, "lidar_mcap_s": round(ours, 4), "python_mcap_protobuf_s": round(ref, 4),
                      "speedup": round(ref / ours, 2), "lidar_mcap_runs": [round(t, 4) for t in ours_runs],
                      "python_runs": [round(t, 4) for t in ref_runs],
                      "note": "lidar_mcap also pairs each scan with its /tf pose and decodes intensity and labels"}))


if __name__ == "__main__":
    main()
