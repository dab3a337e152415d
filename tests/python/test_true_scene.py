"""The scripts of docs/true-scene.md: `benches/true_scene.py` builds the file the bench scores
(the long drive's ground truth copied, byte for byte, as a second ground truth and as a
prediction; refused, leaving nothing, for another drive or a run missing scans), and
`benches/known_space.py` tells observed space (free, or a surface) from what lies behind a
return, outside the beams' elevations or where no beam returned, and scores CD and precision
as `eval` does."""
import json
import subprocess
import sys

import numpy as np
from mcap.reader import make_reader

from conftest import ROOT, load_bench, run

BENCHES = ROOT / "benches"


def load_known_space():
    return load_bench("known_space")


def spherical(azimuth_deg, elevation_deg, distance):
    az, el, distance = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg), np.asarray(distance, float)
    return np.stack([distance * np.cos(el) * np.cos(az), distance * np.cos(el) * np.sin(az),
                     distance * np.sin(el)], -1)


def test_range_image_observes_free_space_and_surfaces_not_what_lies_behind():
    ks = load_known_space()
    # A wall 10 m ahead over ±10° of azimuth, its beams 0.8° apart (every other 0.4° row), and
    # one far return at −39.8°, in the image's lowest row.
    az, el = np.meshgrid(np.arange(-10, 10, 0.2), np.arange(-4.6, 4.6, 0.8))
    wall = spherical(az, el, 10 / (np.cos(np.deg2rad(az)) * np.cos(np.deg2rad(el)))).reshape(-1, 3)
    image = ks.RangeImage(np.vstack([wall, spherical(180.0, -39.8, [30.0])]))
    queries = np.vstack([
        spherical(0.1, 0.2, [5.0, 9.99, 10.4, 12.0]),  # on a beam: in front, on, just behind, behind
        spherical(0.1, 0.6, [5.0, 12.0]),              # between two beams: the rows beside it decide
        spherical(0.1, 6.6, [5.0]),                    # 2° above the top beam: no return near it
        spherical(90.0, 0.2, [0.3, 5.0]),              # where no beam returned, even next to the sensor
        spherical(180.0, -60.0, [5.0]),                # below the image: clamped, it would read -39.8°
    ])
    assert image.observes(queries, 0.5).tolist() == [
        True, True, True, False, True, False, False, False, False, False]
    assert image.observes(queries[2:3], 0.3).tolist() == [False]


def channels(path):
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return {c.topic: summary.statistics.channel_message_counts[c.id] for c in summary.channels.values()}


def payloads(path, topic):
    with open(path, "rb") as f:
        return [m.data for _, _, m in make_reader(f).iter_messages(topics=[topic])]


def metadata_names(path):
    with open(path, "rb") as f:
        return [m.name for m in make_reader(f).iter_metadata()]


def drive(tmp_path, seed, frames, long_frames):
    root = tmp_path / f"sim{seed}"
    run("simulate", root, "--frames", long_frames, "--seed", seed)
    run("ingest", "semantickitti", root, "--frames", f"0..{frames}", "-o", tmp_path / f"{seed}-short.mcap")
    run("ingest", "semantickitti", root, "-o", tmp_path / f"{seed}-long.mcap")
    run("map", tmp_path / f"{seed}-short.mcap", tmp_path / f"{seed}-loo.mcap", "--leave-one-out")
    run("map", tmp_path / f"{seed}-long.mcap", tmp_path / f"{seed}-map.mcap")
    return tmp_path / f"{seed}-loo.mcap", tmp_path / f"{seed}-map.mcap"


def bench(*args):
    return subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True)


def test_true_scene_copies_the_drives_and_the_runs_and_refuses_what_does_not_pair(tmp_path):
    short, long_map = drive(tmp_path, 5, 3, 8)
    nodiff = tmp_path / "nodiff.mcap"
    run("complete", short, nodiff, "--no-diffusion")
    out = tmp_path / "scored.mcap"
    res = bench(BENCHES / "true_scene.py", short, long_map, out, f"/no_diffusion/points={nodiff}")
    assert res.returncode == 0, res.stderr
    assert channels(out) == {"/velodyne/points": 3, "/tf": 3, "/ground_truth/points": 3, "/ground_truth/dense": 3,
                             "/true_scene/points": 3, "/no_diffusion/points": 3}
    truth = payloads(long_map, "/ground_truth/points")[:3]
    assert payloads(out, "/true_scene/points") == truth and payloads(out, "/ground_truth/dense") == truth
    for topic in ["/velodyne/points", "/tf", "/ground_truth/points"]:
        assert payloads(out, topic) == payloads(short, topic)
    assert payloads(out, "/no_diffusion/points") == payloads(nodiff, "/completion/points")
    names = metadata_names(out)
    assert "lidar-mcap.map" in names and "/no_diffusion/points lidar-mcap.completion" in names
    assert "/ground_truth/dense lidar-mcap.map" in names

    # eval and known_space.py agree on CD and precision; the truth scores 0 against itself.
    scored = json.loads(run("eval", out, "--prediction", "/no_diffusion/points,/true_scene/points",
                            "--json").stdout)["summaries"]
    dense = json.loads(run("eval", out, "--prediction", "/true_scene/points", "--ground-truth",
                           "/ground_truth/dense", "--json").stdout)["summary"]
    assert dense["cd"] == 0 and scored["/true_scene/points"]["cd"] > 0
    res = bench(BENCHES / "known_space.py", out, f"nd={out}:/no_diffusion/points", f"truth={out}:/true_scene/points")
    assert res.returncode == 0, res.stderr
    table = {line.split("|")[1].split()[0]: [float(v) for v in line.split("|")[2:7]]
             for line in res.stdout.splitlines() if line.startswith("| nd") or line.startswith("| truth")}
    for name, topic in [("nd", "/no_diffusion/points"), ("truth", "/true_scene/points")]:
        share, cd, known_cd, precision, known_precision = table[name]
        assert abs(cd - scored[topic]["cd"]) < 1e-4 and abs(precision - scored[topic]["precision"]) < 1e-4
        assert 0 < share <= 1 and known_cd <= cd + 1e-4
    assert table["truth"][0] < table["nd"][0]  # the true scene reaches where the neighbours did not look
    # `eval --known-space` is the prototype's rule in the binary: the same numbers.
    known = json.loads(run("eval", out, "--prediction", "/no_diffusion/points,/true_scene/points",
                           "--known-space", "--json").stdout)["summaries"]
    for name, topic in [("nd", "/no_diffusion/points"), ("truth", "/true_scene/points")]:
        share, _, known_cd, _, known_precision = table[name]
        got = known[topic]
        assert abs(got["known_share"] - share) < 1e-4 and abs(got["known_cd"] - known_cd) < 1e-4
        assert abs(got["known_precision"] - known_precision) < 1e-4
    # With the scan's own beams (`map`'s ground truth, not this one) more of the truth is known.
    own = bench(BENCHES / "known_space.py", out, f"truth={out}:/true_scene/points", "--own-scan")
    assert own.returncode == 0, own.stderr
    assert float(own.stdout.splitlines()[-1].split("|")[2]) > table["truth"][0]

    # Refused, leaving nothing: a long drive of another seed, and a run that misses a scan.
    _, other = drive(tmp_path, 6, 3, 8)
    res = bench(BENCHES / "true_scene.py", short, other, tmp_path / "no.mcap")
    assert res.returncode != 0 and "not the same drive" in res.stderr
    partial = tmp_path / "partial.mcap"
    run("complete", short, partial, "--no-diffusion", "--limit", "2")
    res = bench(BENCHES / "true_scene.py", short, long_map, tmp_path / "no.mcap", f"/p={partial}")
    assert res.returncode != 0 and "2 messages" in res.stderr
    assert not (tmp_path / "no.mcap").exists() and not (tmp_path / "no.mcap.partial").exists()
