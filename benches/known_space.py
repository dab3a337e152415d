"""A prototype of CD and precision in *known space*, the way SemanticKITTI's scene-completion
benchmark scores only the voxels its accumulated scans observed: a predicted point counts
against the ground truth only where one of the scans that built that ground truth saw it, i.e.
a beam of that scan reached it (passed through, or stopped on a surface there). Elsewhere the
ground truth does not know whether a surface is there, so a point there is neither right nor
wrong. Ground truth from a few neighbouring scans (the real frames') leaves much of a true
completion unobserved; `benches/true_scene.sh` shows it scoring the truth below the scan.

    python benches/known_space.py INPUT.mcap NAME=FILE[:TOPIC] ... [--margin 0.5] [--own-scan]

INPUT holds the scans (/velodyne/points with /tf) and the ground truth (/ground_truth/points)
of `map --leave-one-out`: scan k's ground truth was built from every other scan of the file
(`--own-scan`: from all of them, for `map`'s). Each prediction is FILE's TOPIC (default
/completion/points), paired with the scans by timestamp. The range image of a scan has
0.4° × 0.4° cells (azimuth × elevation) holding the farthest return; a point is observed by
that scan when its cell or an elevation neighbour reached within `--margin` m of it. Prints,
per prediction, the means over scans of: the share of its points in known space, CD and
precision (`eval`'s: area under 0.05-0.1 m), and the same over the known points only (the
ground truth's side of CD, every ground-truth point to the whole prediction, is unchanged).
"""
import argparse

import numpy as np
from scipy.spatial import cKDTree

import lidar_mcap

COLUMNS, ROWS, CELL = 900, 200, np.deg2rad(0.4)
THRESHOLDS = np.linspace(0.05, 0.1, 100)


def cells(points):
    horizontal = np.hypot(points[:, 0], points[:, 1])
    azimuth = (np.arctan2(points[:, 1], points[:, 0]) + np.pi) / (2 * np.pi) * COLUMNS
    elevation = np.floor(np.arctan2(points[:, 2], horizontal) / CELL) + ROWS // 2
    return (azimuth.astype(int).clip(0, COLUMNS - 1), elevation.astype(int).clip(0, ROWS - 1),
            np.hypot(horizontal, points[:, 2]))


class RangeImage:
    """The farthest return per cell of one sensor-frame scan (0 where none)."""

    def __init__(self, scan):
        column, row, reach = cells(scan)
        self.reach = np.zeros((COLUMNS, ROWS))
        np.maximum.at(self.reach, (column, row), reach)

    def observes(self, points, margin):
        column, row, distance = cells(points)
        reach = np.maximum.reduce([self.reach[column, (row + d).clip(0, ROWS - 1)] for d in (-1, 0, 1)])
        return (reach > 0) & (reach >= distance - margin)


def precision(distances):
    return float(np.mean([(distances < t).mean() for t in THRESHOLDS])) if len(distances) else float("nan")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("input")
    parser.add_argument("predictions", nargs="+", metavar="NAME=FILE[:TOPIC]")
    parser.add_argument("--margin", type=float, default=0.5)
    parser.add_argument("--own-scan", action="store_true")
    args = parser.parse_args()
    scans = list(lidar_mcap.read_scans(args.input))
    images = [RangeImage(s.points.astype(np.float64)) for s in scans]
    truth = {s.timestamp_ns: s.points.astype(np.float64)
             for s in lidar_mcap.read_scans(args.input, topic="/ground_truth/points")}
    print("| prediction | known share | cd | known cd | precision | known precision |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for spec in args.predictions:
        name, rest = spec.split("=", 1)
        path, _, topic = rest.partition(":")
        predicted = {s.timestamp_ns: s.points.astype(np.float64)
                     for s in lidar_mcap.read_scans(path, topic=topic or "/completion/points")}
        rows = []
        for k, scan in enumerate(scans):
            if scan.timestamp_ns not in predicted or scan.timestamp_ns not in truth:
                continue
            points, gt = predicted[scan.timestamp_ns], truth[scan.timestamp_ns]
            world = points @ scan.pose[:3, :3].T + scan.pose[:3, 3]
            known = np.zeros(len(points), bool)
            for j, other in enumerate(scans):
                if j != k or args.own_scan:
                    local = np.linalg.inv(other.pose)
                    known |= images[j].observes(world @ local[:3, :3].T + local[:3, 3], args.margin)
            to_truth = cKDTree(gt).query(points, workers=-1)[0]
            to_points = cKDTree(points).query(gt, workers=-1)[0].mean()
            rows.append([known.mean(), (to_truth.mean() + to_points) / 2,
                         (to_truth[known].mean() + to_points) / 2,
                         precision(to_truth), precision(to_truth[known])])
        mean = np.nanmean(np.array(rows), axis=0)
        print(f"| {name} ({len(rows)} scans) | " + " | ".join(f"{v:.4f}" for v in mean) + " |")


if __name__ == "__main__":
    main()
