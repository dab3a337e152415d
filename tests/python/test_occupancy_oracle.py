"""`benches/occupancy_oracle.py` (docs/occupancy.md#how-far-a-perfect-classifier-would-go): the
oracle fill on clouds whose every cell is known, and on a real run, the base row equal to
`eval`'s and the oracle reaching more of the unseen ground truth."""
import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial import cKDTree

from conftest import ROOT, load_bench, run

SCRIPT = ROOT / "benches" / "occupancy_oracle.py"


def load():
    return load_bench("occupancy_oracle")


def test_the_oracle_fills_the_truths_slices_in_the_scans_tiles_beyond_the_clearance():
    fill = load().oracle_fill
    scan = np.array([[1.0, 1.0, 0.0]])  # marks the tile x, y in [0, 10)
    truth = np.array([
        [0.5, 0.5, -1.0], [0.55, 0.52, -0.9],  # one slice of the cell centred at (0.6, 0.6)
        [15.0, 15.0, 0.0],                      # a tile the scan does not mark
        [9.0, 0.5, 0.0],                        # 9 m from the sensor
    ])
    far = np.array([[-30.0, -30.0, 0.0]])
    got = fill(scan, truth, far, 0.5, 5.0)
    expected = [[x, y, -0.95] for x in (0.5, 0.7) for y in (0.5, 0.7)]
    np.testing.assert_allclose(sorted(map(tuple, got)), expected, atol=1e-9)
    # The point at 9 m is filled once the range allows it; a completion point next to one
    # candidate takes that one away.
    assert len(fill(scan, truth, far, 0.5, np.inf)) == 8
    near = np.array([[0.5, 0.5, -0.95]])
    got = fill(scan, truth, near, 0.1, 5.0)
    assert len(got) == 3 and not any(np.allclose(p, near[0]) for p in got)
    # A completion point at exactly the clearance removes the candidate, as the stage's
    # `d > clearance` does: one 0.5 m straight above a candidate at z = -1 (exact in binary).
    level = np.array([[0.5, 0.5, -1.0], [0.55, 0.52, -1.0]])
    candidate = fill(scan, level, far, 0.5, 5.0)[0]
    above = (candidate + [0.0, 0.0, 0.5])[None]
    assert len(fill(scan, level, above, 0.5, 5.0)) == 3
    # As `map` marks tiles: a scan point at or below -4 m, or 50 m away in 3-D though nearer in
    # x-y, marks none, so the truth in their tiles is not filled.
    low_or_far = np.array([[15.0, 15.0, -4.0], [-25.0, 35.0, 30.0]])
    truth_there = np.array([[15.1, 15.1, -1.0], [-25.1, 35.1, 0.0]])
    assert len(fill(low_or_far, truth_there, far, 0.5, np.inf)) == 0
    assert len(fill(low_or_far + [0.0, 0.0, 0.5], truth_there[:1], far, 0.5, np.inf)) == 4


def test_the_regions_split_the_missing_slices_by_range_occlusion_and_height_and_count_the_stages():
    regions = load().region_counts
    scan = np.array([[5.0, 0.1, 0.0], [1.0, 1.0, -1.7]])  # a wall 5 m ahead; the ground
    truth = np.array([
        [8.1, 0.1, 0.0],    # behind the wall, above ground
        [3.0, 0.1, -1.6],   # in front of it, ground
        [20.0, 5.0, -1.6],  # beyond 15 m in its own tile: not in the crop (no scan point there)
        [1.0, 1.0, -1.7],   # next to the completion: not missing
    ])
    completion = np.array([[1.0, 1.0, -1.7]])
    stage = np.array([[8.15, 0.2, 0.1]])  # a point of the stage in the first slice
    got = regions(scan, truth, cKDTree(completion), stage)
    assert got[(False, True, False)] == (1, 1)
    assert got[(False, False, True)] == (1, 0)
    assert sum(n for n, _ in got.values()) == 2


def test_the_oracle_of_a_run_starts_from_evals_numbers_and_reaches_more_of_the_unseen(tmp_path):
    root = tmp_path / "sim"
    run("simulate", root, "--frames", 3, "--seed", 7)
    run("ingest", "semantickitti", root, "-o", tmp_path / "drive.mcap")
    scored = tmp_path / "map.mcap"
    run("map", tmp_path / "drive.mcap", scored)
    base = tmp_path / "nodiff.mcap"
    run("complete", scored, base, "--no-diffusion")
    summary = json.loads(run("eval", base, "--json").stdout)["summary"]

    res = subprocess.run([sys.executable, SCRIPT, base], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    rows = {line.split("|")[1].strip(): [float(v.replace(",", "")) for v in line.split("|")[2:-1]]
            for line in res.stdout.splitlines()[2:]}
    alone = rows["completion alone"]
    assert alone[0] == pytest.approx(summary["cd"], abs=1e-4)
    assert alone[4] == pytest.approx(summary["unseen_recall_0.2"], abs=1e-4)
    oracle = rows["oracle, clearance 0.3"]
    assert oracle[0] < alone[0] and oracle[4] > alone[4] and oracle[-1] > 0
