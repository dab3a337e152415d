"""Where a completion's Chamfer distance comes from: `eval`'s CD, (mean prediction→ground truth
+ mean ground truth→prediction) / 2, split into its two sides, and the ground-truth side split
by how far each ground-truth point lies from the prediction. A ground-truth point 3 m from every
predicted point adds 3 m to its side's sum, so a few per cent of the ground truth that no
predicted point reaches (a side street behind a wall, the far edge of the crop) can weigh as
much as the precision of everything else.

    python benches/cd_budget.py INPUT.mcap NAME=FILE[:TOPIC] ... [--max-scans N] [--plot OUT.png --scan K]

INPUT holds the scans (/velodyne/points) and their ground truth (/ground_truth/points); each
prediction is FILE's TOPIC (default /completion/points), paired with the ground truth by
timestamp. Prints, per prediction, means over the scans of: CD; the prediction's side; the
ground truth's side; the ground truth's side summed over its points at 0.5-1, 1-2 and at least
2 m from the prediction (each over all ground-truth points, so the parts add up to the side) and
the share of ground-truth points at 0.5 m or more; of that part, what lies under and over 15 m of
horizontal range from the sensor and what is also 0.5 m or more from every scan point (unseen);
and the CD with the distances of the ground-truth points 0.5 m or more from the prediction set
to zero, nothing else changed: what that part costs (points added to reach them would change the
prediction's side too, so it is not a bound).
`--plot` draws, for the first prediction's scan K (0-based among its scans with ground truth,
default 0), a bird's-eye view of
the scan, the prediction and the ground truth 0.5 m or more from it, coloured by that distance
(needs matplotlib).
"""
import argparse
import sys

import numpy as np
from scipy.spatial import cKDTree

import lidar_mcap

BANDS = [(0.5, 1.0), (1.0, 2.0), (2.0, np.inf)]
FAR, NEAR_RANGE = 0.5, 15.0


def budget(prediction, truth, scan):
    """The row of one scan: see the module's doc for the columns."""
    to_truth = cKDTree(truth).query(prediction, workers=-1)[0]
    to_prediction = cKDTree(prediction).query(truth, workers=-1)[0]
    n = len(truth)
    far = to_prediction >= FAR
    part = lambda mask: to_prediction[mask].sum() / n  # noqa: E731
    horizontal = np.hypot(truth[:, 0], truth[:, 1])
    unseen = cKDTree(scan).query(truth, workers=-1)[0] >= FAR
    side_p, side_g = to_truth.mean(), to_prediction.mean()
    return [(side_p + side_g) / 2, side_p, side_g,
            *[part((to_prediction >= lo) & (to_prediction < hi)) for lo, hi in BANDS], far.mean(),
            part(far & (horizontal < NEAR_RANGE)), part(far & (horizontal >= NEAR_RANGE)), part(far & unseen),
            (side_p + side_g - part(far)) / 2]


HEADER = ["prediction", "cd", "prediction→gt", "gt→prediction", "gt part 0.5-1 m", "1-2 m", "≥ 2 m",
          "gt share ≥ 0.5 m", "≥ 0.5 m, range < 15 m", "range ≥ 15 m", "≥ 0.5 m and unseen",
          "cd with the ≥ 0.5 m part at zero"]


def plot(out, scan, prediction, truth, title):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    to_prediction = cKDTree(prediction).query(truth, workers=-1)[0]
    far = to_prediction >= FAR
    fig, ax = plt.subplots(figsize=(12, 12))
    ax.scatter(prediction[:, 0], prediction[:, 1], s=0.05, c="tab:green", label="prediction")
    ax.scatter(scan[:, 0], scan[:, 1], s=0.1, c="black", label="scan")
    dots = ax.scatter(truth[far, 0], truth[far, 1], s=0.6, c=np.clip(to_prediction[far], FAR, 3.0),
                      cmap="autumn_r", label=f"ground truth ≥ {FAR} m from the prediction")
    fig.colorbar(dots, ax=ax, shrink=0.6, label="distance to the prediction, m (clipped at 3)")
    ax.set(xlim=(-50, 50), ylim=(-50, 50), aspect="equal", xlabel="x, m", ylabel="y, m", title=title)
    ax.legend(loc="upper left", markerscale=20)
    fig.savefig(out, dpi=80, bbox_inches="tight")


def clouds(path, topic):
    return {s.timestamp_ns: s.points.astype(np.float64) for s in lidar_mcap.read_scans(path, topic=topic)}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("input")
    parser.add_argument("predictions", nargs="+", metavar="NAME=FILE[:TOPIC]")
    parser.add_argument("--max-scans", type=int)
    parser.add_argument("--plot", metavar="OUT.png")
    parser.add_argument("--scan", type=int, default=0)
    args = parser.parse_args()
    if args.max_scans is not None and args.max_scans < 1:
        parser.error("--max-scans must be at least 1")
    scans = clouds(args.input, "/velodyne/points")
    truth = clouds(args.input, "/ground_truth/points")
    stamps = sorted(set(scans) & set(truth))[:args.max_scans]
    print("| " + " | ".join(HEADER) + " |")
    print("| --- |" + " ---: |" * (len(HEADER) - 1))
    for spec in args.predictions:
        name, rest = spec.split("=", 1)
        path, _, topic = rest.partition(":")
        try:
            predicted = clouds(path, topic or "/completion/points")
        except lidar_mcap.LidarMcapError as e:
            sys.exit(f"{path}: {e}")
        paired = [t for t in stamps if t in predicted]
        if not paired:
            sys.exit(f"{path} {topic or '/completion/points'}: no scan of {args.input} has a prediction")
        rows = [budget(predicted[t], truth[t], scans[t]) for t in paired]
        mean = np.mean(np.array(rows), axis=0)
        print(f"| {name} ({len(rows)} scans) | " + " | ".join(f"{v:.4f}" for v in mean) + " |")
        if args.plot and spec == args.predictions[0]:
            if not 0 <= args.scan < len(paired):
                sys.exit(f"--scan {args.scan}: {name} has {len(paired)} scans with ground truth (0..{len(paired) - 1})")
            t = paired[args.scan]
            plot(args.plot, scans[t], predicted[t], truth[t], f"{name}, scan {args.scan}: CD {rows[args.scan][0]:.4f}")


if __name__ == "__main__":
    main()
