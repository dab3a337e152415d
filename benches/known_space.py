"""The prototype of `eval --known-space` (its rule, in the binary since issue 26's eleventh round;
kept as the independent check that `tests/python/test_true_scene.py` holds `eval` to): CD and
precision in *known space*, the way SemanticKITTI's scene-completion
benchmark scores only the voxels its accumulated scans observed: a predicted point counts
against the ground truth only where one of the scans that built that ground truth saw it, i.e.
a beam of that scan reached it (passed through, or stopped on a surface there). Elsewhere the
ground truth does not know whether a surface is there, so a point there is neither right nor
wrong. Ground truth from a few neighbouring scans (the real frames') leaves much of a true
completion unobserved; `benches/true_scene.sh` shows it scoring the truth's precision below
the scan's, and its CD below the default completion's.

    python benches/known_space.py INPUT.mcap NAME=FILE[:TOPIC] ... [--margin 0.5] [--own-scan]

INPUT holds the scans (/velodyne/points with /tf) and the ground truth (/ground_truth/points)
of `map --leave-one-out`: scan k's ground truth was built from every other scan of the file
(`--own-scan`: from all of them, for `map`'s). Each prediction is FILE's TOPIC (default
/completion/points), paired with the scans by timestamp. The range image of a scan has
0.4° × 0.4° cells (azimuth × elevation, ±40° of elevation) holding the farthest return. A point
is observed by that scan when the farthest return of its cell, or of the cell above or below it,
is at least as far as the point less `--margin` m: the beam passed through the point's
neighbourhood or stopped on it. Taking the farther of three cells is a choice: it counts a
little of the space just behind an occluding edge as observed (on true_scene.sh's drive 101 the
true scene's known share is 0.793 with it and 0.757 with the cell's own return alone; the
ranking does not change).
Prints, per prediction, the means over scans of: the share of its points in known space, CD and
precision (`eval`'s definitions: Simpson's rule over 0.05-0.1 m), and the same over the known
points only (the ground truth's side of CD, every ground-truth point to the whole prediction,
is unchanged).
"""
import argparse
import sys

import numpy as np
from scipy.integrate import simpson
from scipy.spatial import cKDTree

import lidar_mcap

COLUMNS, ROWS, CELL = 900, 200, np.deg2rad(0.4)  # rows: −40° to +40° of elevation
THRESHOLDS = np.linspace(0.05, 0.1, 100)


def cells(points):
    """Column, row and range of each point; the row is −1 outside the image's elevations."""
    horizontal = np.hypot(points[:, 0], points[:, 1])
    azimuth = (np.arctan2(points[:, 1], points[:, 0]) + np.pi) / (2 * np.pi) * COLUMNS
    row = (np.floor(np.arctan2(points[:, 2], horizontal) / CELL) + ROWS // 2).astype(int)
    row[(row < 0) | (row >= ROWS)] = -1
    return azimuth.astype(int).clip(0, COLUMNS - 1), row, np.hypot(horizontal, points[:, 2])


class RangeImage:
    """The farthest return per cell of one sensor-frame scan (0 where none)."""

    def __init__(self, scan):
        column, row, reach = cells(scan)
        inside = row >= 0
        self.reach = np.zeros((COLUMNS, ROWS))
        np.maximum.at(self.reach, (column[inside], row[inside]), reach[inside])

    def observes(self, points, margin):
        column, row, distance = cells(points)
        reach = np.maximum.reduce([self.reach[column, (row + d).clip(0, ROWS - 1)] for d in (-1, 0, 1)])
        return (row >= 0) & (reach > 0) & (reach >= distance - margin)


def precision(distances):
    """`eval`'s precision: the area under the share closer than t, over t in 0.05-0.1 m."""
    if not len(distances):
        return float("nan")
    curve = [(distances < t).mean() for t in THRESHOLDS]
    return float(simpson(curve, x=THRESHOLDS) / simpson(np.ones_like(THRESHOLDS), x=THRESHOLDS))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("input")
    parser.add_argument("predictions", nargs="+", metavar="NAME=FILE[:TOPIC]")
    parser.add_argument("--margin", type=float, default=0.5)
    parser.add_argument("--own-scan", action="store_true")
    args = parser.parse_args()
    scans = list(lidar_mcap.read_scans(args.input))
    images = [RangeImage(s.points.astype(np.float64)) for s in scans]
    local_from_world = [np.linalg.inv(s.pose) for s in scans]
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
            for j, (image, local) in enumerate(zip(images, local_from_world)):
                if j != k or args.own_scan:
                    known |= image.observes(world @ local[:3, :3].T + local[:3, 3], args.margin)
            to_truth = cKDTree(gt).query(points, workers=-1)[0]
            to_points = cKDTree(points).query(gt, workers=-1)[0].mean()
            rows.append([known.mean(), (to_truth.mean() + to_points) / 2,
                         (to_truth[known].mean() + to_points) / 2,
                         precision(to_truth), precision(to_truth[known])])
        if not rows:
            sys.exit(f"{path} {topic or '/completion/points'}: no scan of {args.input} has both a prediction "
                     "and a ground truth")
        mean = np.nanmean(np.array(rows), axis=0)
        print(f"| {name} ({len(rows)} scans) | " + " | ".join(f"{v:.4f}" for v in mean) + " |")


if __name__ == "__main__":
    main()
