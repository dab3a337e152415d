"""The scripts of docs/true-scene.md: `benches/true_scene.py` builds the file the bench scores
(the long drive's ground truth copied, byte for byte, as a second ground truth and as a
prediction, and refused for another drive), and `benches/known_space.py`'s range image tells
observed space (free or surface) from what lies behind a return or where no beam returned."""
import importlib.util
import json
import subprocess
import sys

import numpy as np
from mcap.reader import make_reader

from conftest import ROOT, run

BENCHES = ROOT / "benches"


def load_known_space():
    spec = importlib.util.spec_from_file_location("known_space", BENCHES / "known_space.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_range_image_observes_free_space_and_surfaces_not_what_lies_behind():
    ks = load_known_space()
    # A wall at x = 10 m seen over ±10° of azimuth and ±5° of elevation.
    az, el = np.meshgrid(np.deg2rad(np.arange(-10, 10, 0.2)), np.deg2rad(np.arange(-5, 5, 0.2)))
    rng = 10 / (np.cos(az) * np.cos(el))
    wall = np.stack([rng * np.cos(el) * np.cos(az), rng * np.cos(el) * np.sin(az), rng * np.sin(el)], -1)
    image = ks.RangeImage(wall.reshape(-1, 3))
    queries = np.array([[5.0, 0, 0],      # in front of the wall: the beam passed through
                        [10.0, 0.1, 0],   # on the wall
                        [10.4, 0, 0],     # within the margin behind it
                        [12.0, 0, 0],     # behind it: occluded
                        [-5.0, 0, 0],     # where no beam returned
                        [5.0, 0, 3.0]])   # above the wall's top beam (31°): no return there
    assert image.observes(queries, 0.5).tolist() == [True, True, True, False, False, False]
    assert image.observes(queries[2:3], 0.3).tolist() == [False]


def channels(path):
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return {c.topic: summary.statistics.channel_message_counts[c.id] for c in summary.channels.values()}


def payloads(path, topic):
    with open(path, "rb") as f:
        return [m.data for _, _, m in make_reader(f).iter_messages(topics=[topic])]


def drive(tmp_path, seed, frames, long_frames):
    root = tmp_path / f"sim{seed}"
    run("simulate", root, "--frames", long_frames, "--seed", seed)
    run("ingest", "semantickitti", root, "--frames", f"0..{frames}", "-o", tmp_path / f"{seed}-short.mcap")
    run("ingest", "semantickitti", root, "-o", tmp_path / f"{seed}-long.mcap")
    run("map", tmp_path / f"{seed}-short.mcap", tmp_path / f"{seed}-loo.mcap", "--leave-one-out")
    run("map", tmp_path / f"{seed}-long.mcap", tmp_path / f"{seed}-map.mcap")
    return tmp_path / f"{seed}-loo.mcap", tmp_path / f"{seed}-map.mcap"


def test_true_scene_copies_the_long_drives_ground_truth_and_refuses_another_drive(tmp_path):
    short, long_map = drive(tmp_path, 5, 3, 8)
    out = tmp_path / "scored.mcap"
    script = [sys.executable, str(BENCHES / "true_scene.py")]
    res = subprocess.run([*script, short, long_map, out, f"/raw/points={short}"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    # The "run" here is the short file itself, which has no /completion/points: no channel.
    assert channels(out) == {"/velodyne/points": 3, "/tf": 3, "/ground_truth/points": 3,
                             "/ground_truth/dense": 3, "/true_scene/points": 3}
    truth = payloads(long_map, "/ground_truth/points")[:3]
    assert payloads(out, "/true_scene/points") == truth
    assert payloads(out, "/ground_truth/dense") == truth
    assert payloads(out, "/ground_truth/points") == payloads(short, "/ground_truth/points")
    scored = json.loads(run("eval", out, "--prediction", "/true_scene/points,/velodyne/points",
                            "--ground-truth", "/ground_truth/dense", "--json").stdout)["summaries"]
    assert scored["/true_scene/points"]["cd"] == 0 and scored["/velodyne/points"]["cd"] > 0
    # A long drive of another seed: refused, and nothing named as output is left behind.
    _, other = drive(tmp_path, 6, 3, 8)
    res = subprocess.run([*script, short, other, tmp_path / "no.mcap"], capture_output=True, text=True)
    assert res.returncode != 0 and "not the same drive" in res.stderr
    assert not (tmp_path / "no.mcap").exists()
