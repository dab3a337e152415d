"""How much any fill could buy: the CD of a completion plus exactly the unseen ground truth
(the ground-truth points farther than 0.5 m from every scan point, `eval`'s unseen part), next
to the completion's own CD. A diffusion stage adds points where the sensor did not see and
moves nothing else, so with `--no-diffusion`'s output this is the CD of a perfect fill, and its
ratio to `--no-diffusion`'s CD is the best any diffusion could reach on that ground truth.

    python benches/fill_bound.py INPUT.mcap COMPLETED.mcap [COMPLETED.mcap ...]

INPUT holds the scans (/velodyne/points) and the ground truth (/ground_truth/points, e.g. of
`map --leave-one-out`); each COMPLETED is a `complete` output of it (/completion/points), the
first the one the perfect fill is added to. Prints one line per scan and the means. CD is
`eval`'s own (`lidar_mcap.metrics.chamfer`), and the unseen part is `eval`'s (at least 0.5 m).
"""
import argparse

import numpy as np
from scipy.spatial import cKDTree

import lidar_mcap
from lidar_mcap.metrics import chamfer

UNSEEN_DISTANCE = 0.5


def clouds(path, topic):
    return {s.timestamp_ns: s.points.astype(np.float64) for s in lidar_mcap.read_scans(path, topic=topic)}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("input")
    parser.add_argument("completed", nargs="+")
    args = parser.parse_args()
    scans = clouds(args.input, "/velodyne/points")
    truth = clouds(args.input, "/ground_truth/points")
    completed = [clouds(path, "/completion/points") for path in args.completed]
    rows = []
    for stamp in sorted(completed[0]):
        scan, gt = scans[stamp], truth[stamp]
        unseen = gt[cKDTree(scan).query(gt)[0] >= UNSEEN_DISTANCE]
        row = [chamfer(c[stamp], gt) for c in completed]
        row += [chamfer(np.vstack([completed[0][stamp], unseen]), gt), len(unseen) / len(gt)]
        rows.append(row)
        print(stamp, " ".join(f"{v:.4f}" for v in row))
    mean = np.array(rows).mean(axis=0)
    names = [*args.completed, f"{args.completed[0]} + the unseen ground truth"]
    for name, value in zip(names, mean):
        print(f"cd {value:.4f} ({value / mean[0]:.3f} x the first): {name}")
    print(f"unseen share {mean[-1]:.3f} over {len(rows)} scans")


if __name__ == "__main__":
    main()
