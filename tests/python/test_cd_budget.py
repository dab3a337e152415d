"""`benches/cd_budget.py` (docs/true-scene.md#where-the-chamfer-distance-comes-from): the split
of CD into its sides and of the ground truth's side by distance to the prediction, by range and
by whether the scan saw the point, on clouds whose every distance is known; and on a real run,
the CD `eval` prints, the parts adding up to the side, and the refusal of a file whose scans
have no prediction."""
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, load_bench, run

SCRIPT = ROOT / "benches" / "cd_budget.py"


def load():
    return load_bench("cd_budget")


def test_the_budget_splits_cd_as_computed_by_hand():
    budget = load().budget
    prediction = np.array([[0, 0, 0], [1, 0, 0], [20, 0, 0]], float)
    # Distances to the prediction: 0, 0, 1.5 and 2.2 (ranges 2.5 and 2.2 m), 0.7 and 3.0 (20 m).
    truth = np.array([[0, 0, 0], [1, 0, 0], [2.5, 0, 0], [-2.2, 0, 0], [20, 0.7, 0], [20, 3, 0]], float)
    # From the scan: 0, 1 (unseen, but reached), 2.5, 2.2, 0.2 (seen) and 2.5.
    scan = np.array([[0, 0, 0], [20, 0.5, 0]], float)
    side_p, side_g = 0.7 / 3, (1.5 + 2.2 + 0.7 + 3.0) / 6
    expected = [(side_p + side_g) / 2, side_p, side_g,
                0.7 / 6, 1.5 / 6, (2.2 + 3.0) / 6, 4 / 6,  # the bands and the share at 0.5 m or more
                (1.5 + 2.2) / 6, (0.7 + 3.0) / 6,          # under and over 15 m of range
                (1.5 + 2.2 + 3.0) / 6,                     # far and unseen: not the 0.7 m point the scan saw
                side_p / 2]                                # every far point reached: the prediction's side
    assert budget(prediction, truth, scan) == pytest.approx(expected)


def test_the_budget_of_a_run_adds_up_to_evals_cd_and_refuses_a_file_without_predictions(tmp_path):
    root = tmp_path / "sim"
    run("simulate", root, "--frames", 3, "--seed", 7)
    run("ingest", "semantickitti", root, "-o", tmp_path / "drive.mcap")
    scored = tmp_path / "loo.mcap"
    run("map", tmp_path / "drive.mcap", scored, "--leave-one-out")
    nodiff = tmp_path / "nodiff.mcap"
    run("complete", scored, nodiff, "--no-diffusion")
    cd = json.loads(run("eval", nodiff, "--json").stdout)["summary"]["cd"]

    res = subprocess.run([sys.executable, SCRIPT, scored, f"nd={nodiff}"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    row = [float(v) for v in res.stdout.splitlines()[-1].split("|")[2:-1]]
    assert res.stdout.splitlines()[-1].startswith("| nd (3 scans) |")
    total, side_p, side_g, *bands = row[:6]
    assert abs(total - cd) < 1e-4 and abs((side_p + side_g) / 2 - total) < 1e-4
    far = sum(bands)
    assert 0 < far < side_g and abs(row[7] + row[8] - far) < 1e-3 and row[9] <= far + 1e-4
    assert abs(row[10] - (side_p + side_g - far) / 2) < 1e-3

    res = subprocess.run([sys.executable, SCRIPT, scored, f"none={scored}:/no/such/topic"],
                         capture_output=True, text=True)
    assert res.returncode != 0 and "no messages on /no/such/topic" in res.stderr
    assert "Traceback" not in res.stderr
    for bad, says in [(["--max-scans", "0"], "at least 1"), (["--plot", tmp_path / "p.png", "--scan", "3"], "has 3 scans")]:
        res = subprocess.run([sys.executable, SCRIPT, scored, f"nd={nodiff}", *map(str, bad)],
                             capture_output=True, text=True)
        assert res.returncode != 0 and says in res.stderr and "Traceback" not in res.stderr, res.stderr
