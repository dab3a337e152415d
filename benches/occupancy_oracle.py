"""How far the occupancy stage could go with a perfect network: the completion plus the stage's
fill placed by the ground truth's own slice occupancy instead of the network's, scored by
`eval`'s metrics.

    python benches/occupancy_oracle.py COMPLETED.mcap [COMPLETED.mcap ...] [--max-scans N]
        [--default DEFAULT.mcap ...]

Each COMPLETED is a `complete --no-occupancy` output (/velodyne/points, /ground_truth/points,
/completion/points). The oracle marks every (cell, slice) of the default grid (0.4 m cells over
the 50 m crop, 20 slices of 0.4 m from z = -4 m) that holds a ground-truth point, in the crop's
tiles as `complete` chooses them, and fills it as the stage does: four points, a 2 x 2 grid a
quarter cell from the centre, at the mean height of those ground-truth points, each kept only
beyond the clearance from the completion. Rows: the completion alone, then the oracle within
15 m of the sensor and over the whole crop, at clearances 0.5 and 0.3. Prints `eval`'s summary
values (means over scans, then over files). It reads the ground truth, so it is a bound on the
stage, not a stage.

With `--default` (one per COMPLETED: the default `complete` of the same scans, whose stage appends
its points after the rest) it also splits the slices the oracle fills, those whose cell centre at
the ground truth's mean height lies 0.5 m or more from the completion, by range (under or over 15 m), by occlusion (more than
1 m behind the nearest return above z = -1.3 m in the same 0.5 degree of azimuth) and by height
(ground: slices below z = -0.8 m), and gives the share of each that the shipped network's fill
reaches (a point of the stage in the same cell and slice; a point on a slice boundary, where the
stage's height offset is clamped, counts for both slices).
"""
import argparse

import numpy as np
from scipy.spatial import cKDTree

import lidar_mcap
from lidar_mcap.metrics import evaluate

CELL, RADIUS, TILE = 0.4, 50.0, 10.0
MIN_Z, SLICE, SLICES = -4.0, 0.4, 20
SIDE = int(round(2 * RADIUS / CELL))
KEYS = ["cd", "precision", "recall", "fscore", "unseen_recall_0.2", "unseen_precision_0.2", "jsd_bev"]


def clouds(path, topic):
    return {s.timestamp_ns: s.points[:, :3].astype(np.float64) for s in lidar_mcap.read_scans(path, topic=topic)}


def crop_cells(scan):
    """The cells `complete`'s stage predicts: centre within the radius, in a 10 m tile that a scan
    point within the radius (3-D) and above MIN_Z marks (`map`'s rule)."""
    kept = scan[(np.linalg.norm(scan, axis=1) < RADIUS) & (scan[:, 2] > MIN_Z)]
    tiles = set(map(tuple, np.floor(kept[:, :2] / TILE).astype(np.int64)))
    centre = (np.arange(SIDE) + 0.5) * CELL - RADIUS
    cx, cy = np.meshgrid(centre, centre, indexing="ij")
    in_tile = np.zeros(cx.shape, bool)
    tx, ty = np.floor(cx / TILE).astype(np.int64), np.floor(cy / TILE).astype(np.int64)
    for a, b in tiles:
        in_tile |= (tx == a) & (ty == b)
    return in_tile & (np.hypot(cx, cy) < RADIUS), cx, cy


def slices_of(points):
    """(slice, i, j) of every point and which of them fall in the grid."""
    i = np.floor((points[:, 0] + RADIUS) / CELL).astype(np.int64)
    j = np.floor((points[:, 1] + RADIUS) / CELL).astype(np.int64)
    k = np.floor((points[:, 2] - MIN_Z) / SLICE).astype(np.int64)
    ok = (i >= 0) & (i < SIDE) & (j >= 0) & (j < SIDE) & (k >= 0) & (k < SLICES)
    return k[ok], i[ok], j[ok], ok


def truth_slices(scan, truth):
    """The crop's (slice, i, j) that hold ground truth, their mean heights, and the cell centres."""
    mask, cx, cy = crop_cells(scan)
    k, i, j, ok = slices_of(truth)
    count = np.zeros((SLICES, SIDE, SIDE))
    height = np.zeros((SLICES, SIDE, SIDE))
    np.add.at(count, (k, i, j), 1.0)
    np.add.at(height, (k, i, j), truth[ok, 2])
    kk, ii, jj = np.nonzero((count > 0) & mask[None])
    return kk, ii, jj, height[kk, ii, jj] / count[kk, ii, jj], cx, cy


def oracle_candidates(scan, truth):
    """The oracle's points, four per ground-truth slice of the crop as the stage places them, and
    the range of each one's cell."""
    _, ii, jj, zs, cx, cy = truth_slices(scan, truth)
    x, y = cx[ii, jj], cy[ii, jj]
    quarter = CELL / 4
    points = np.concatenate([
        np.stack([x + dx * quarter, y + dy * quarter, zs], 1) for dx in (-1, 1) for dy in (-1, 1)
    ])
    return points, np.tile(np.hypot(x, y), 4)


def distances_within(tree, points, largest):
    """Each point's distance to the tree's cloud, exact up to and including `largest` (inf beyond).
    The stage keeps a point whose nearest completed point is farther than the clearance; scipy's
    bound excludes points at exactly it, so the search reaches a hair beyond."""
    distance, _ = tree.query(points, distance_upper_bound=np.nextafter(largest, np.inf))
    return distance


def kept(points, reach, distance, clearance, max_range):
    """The oracle's points the stage would keep: in cells within `max_range`, beyond the clearance."""
    return points[(reach < max_range) & (distance > clearance)]


def oracle_fill(scan, truth, completion, clearance, max_range):
    points, reach = oracle_candidates(scan, truth)
    return kept(points, reach, distances_within(cKDTree(completion), points, clearance), clearance, max_range)


REGIONS = [(far, occluded, ground) for far in (False, True) for occluded in (False, True) for ground in (False, True)]


def region_counts(scan, truth, completion_tree, stage_points):
    """Per region (beyond 15 m, occluded, ground): the slices the oracle fills, and how many of
    them hold a point of the stage. `completion_tree` is a cKDTree of the completion."""
    kk, ii, jj, zs, cx, cy = truth_slices(scan, truth)
    x, y = cx[ii, jj], cy[ii, jj]
    missing = distances_within(completion_tree, np.stack([x, y, zs], 1), 0.5) > 0.5
    above = scan[scan[:, 2] > -1.3]
    bins = 720
    azimuth = lambda px, py: (((np.arctan2(py, px) + np.pi) / (2 * np.pi)) * bins).astype(np.int64) % bins
    first = np.full(bins, np.inf)
    np.minimum.at(first, azimuth(above[:, 0], above[:, 1]), np.hypot(above[:, 0], above[:, 1]))
    reach = np.hypot(x, y)
    occluded = reach > first[azimuth(x, y)] + 1.0
    ground = MIN_Z + (kk + 1) * SLICE <= -0.8 + 1e-6
    filled = np.zeros((SLICES, SIDE, SIDE), bool)
    for nudge in (-1e-3 * SLICE, 1e-3 * SLICE):
        sk, si, sj, _ = slices_of(stage_points + [0.0, 0.0, nudge])
        filled[sk, si, sj] = True
    hit = filled[kk, ii, jj]
    out = {}
    for region in REGIONS:
        sel = missing & ((reach >= 15) == region[0]) & (occluded == region[1]) & (ground == region[2])
        out[region] = (int(sel.sum()), int((sel & hit).sum()))
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("completed", nargs="+")
    parser.add_argument("--max-scans", type=int, default=None)
    parser.add_argument("--default", action="append", default=[])
    args = parser.parse_args()
    if args.default and len(args.default) != len(args.completed):
        parser.error("give one --default per COMPLETED file")
    regions = {region: [0, 0] for region in REGIONS}
    rows = [("completion alone", None, None)] + [
        (f"oracle{'' if r == np.inf else f' within {r:g} m'}, clearance {c}", c, r)
        for r in (15.0, np.inf) for c in (0.5, 0.3)
    ]
    per_file = {name: [] for name, _, _ in rows}
    added = {name: [] for name, _, _ in rows}
    for index, path in enumerate(args.completed):
        scans, truth = clouds(path, "/velodyne/points"), clouds(path, "/ground_truth/points")
        completed = clouds(path, "/completion/points")
        stamps = sorted(completed)[: args.max_scans]
        frames = {name: [] for name, _, _ in rows}
        defaults = clouds(args.default[index], "/completion/points") if args.default else {}
        for stamp in stamps:
            scan, gt, base = scans[stamp], truth[stamp], completed[stamp]
            # One search of the completion per scan serves every row: exact up to the largest
            # clearance, so each row's own test is exact too.
            tree = cKDTree(base)
            candidates, reach = oracle_candidates(scan, gt)
            distance = distances_within(tree, candidates, max(c for _, c, _ in rows if c is not None))
            if defaults:
                if stamp not in defaults:
                    raise SystemExit(f"{args.default[index]}: no completion of scan {stamp}")
                full = defaults[stamp]
                if len(full) < len(base) or not np.array_equal(full[: len(base)], base):
                    raise SystemExit(f"{path}: the default's scan {stamp} does not extend the completion")
                for region, (n, hit) in region_counts(scan, gt, tree, full[len(base):]).items():
                    regions[region][0] += n
                    regions[region][1] += hit
            for name, clearance, max_range in rows:
                fill = np.empty((0, 3)) if clearance is None else kept(candidates, reach, distance, clearance, max_range)
                frames[name].append(evaluate(np.concatenate([base, fill]), gt, scan=scan))
                added[name].append(len(fill))
        for name in frames:
            per_file[name].append({k: np.mean([f[k] for f in frames[name] if f.get(k) is not None]) for k in KEYS})
    print("| fill | " + " | ".join(KEYS) + " | points added per scan |")
    print("| --- |" + " ---: |" * (len(KEYS) + 1))
    for name, _, _ in rows:
        values = [np.mean([f[k] for f in per_file[name]]) for k in KEYS]
        print(f"| {name} | " + " | ".join(f"{v:.4f}" for v in values) + f" | {np.mean(added[name]):,.0f} |")
    if args.default:
        total = sum(n for n, _ in regions.values())
        print("\n| slices the oracle fills | share | reached by the stage |")
        print("| --- | ---: | ---: |")
        for (far, occluded, ground), (n, hit) in regions.items():
            name = f"{'beyond' if far else 'within'} 15 m, {'occluded' if occluded else 'in view'}, {'ground' if ground else 'above ground'}"
            print(f"| {name} | {n / max(total, 1):.3f} | {hit / max(n, 1):.3f} |")
        hits = sum(hit for _, hit in regions.values())
        print(f"| all | 1.000 | {hits / max(total, 1):.3f} |")


if __name__ == "__main__":
    main()
