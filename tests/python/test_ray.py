"""`python -m lidar_mcap.ray complete` on a local Ray (2 CPUs): 3 shards, one of them killed
mid-run and retried, merged into the unsharded run's messages; a shard that fails twice stops
the run with no output. Messages are compared with the Python `mcap` reader (CRCs checked)."""
import json
import os
import subprocess
import sys

import pytest
from mcap.reader import make_reader

from conftest import ROOT, binary, run

ray = pytest.importorskip("ray", reason="Ray is not installed (tests/run.sh installs it)")

FLAGS = ["--steps", "1", "--no-refine", "--seed", "4"]


def driver(*args):
    env = dict(os.environ, LIDAR_MCAP_BIN=binary(), PYTHONPATH=str(ROOT / "python"))
    return subprocess.run([sys.executable, "-m", "lidar_mcap.ray", "--num-cpus", "2", *map(str, args)],
                          capture_output=True, text=True, env=env, timeout=900)


def messages(path):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        return [(c.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                for _, c, m in reader.iter_messages(log_time_order=False)]


def metadata(path):
    with open(path, "rb") as f:
        return [(m.name, dict(m.metadata)) for m in make_reader(f).iter_metadata()]


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    d = tmp_path_factory.mktemp("ray")
    run("simulate", d / "sim", "--frames", "40", "--seed", "11", "--azimuth-steps", "700")
    run("ingest", "semantickitti", d / "sim", "--sequence", "00", "-o", d / "drive.mcap")
    run("complete", d / "drive.mcap", d / "full.mcap", *FLAGS)
    return d


def test_three_shards_on_ray_with_a_killed_task_equal_the_unsharded_run(drive):
    out = drive / "ray.mcap"
    res = driver("--json", "complete", drive / "drive.mcap", out, "--shards", 3, *FLAGS,
                 "--inject-failure", "1:1")
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    assert [s["scans"] for s in report["shards"]] == ["0..13", "13..26", "26..40"]
    assert [s["attempts"] for s in report["shards"]] == [1, 2, 1], "the killed shard ran again"
    full, merged = messages(drive / "full.mcap"), messages(out)
    assert len(merged) == len(full) == 40 * 3  # scan, /tf, completion
    for a, b in zip(full, merged):
        assert a == b
    # Every input message and metadata record is kept.
    assert [m for m in merged if not m[0].startswith("/completion/")] == messages(drive / "drive.mcap")
    assert metadata(out) == metadata(drive / "full.mcap")
    names = [n for n, _ in metadata(out)]
    assert names == ["lidar-mcap.dataset", "lidar-mcap.completion"], names
    assert not [p for p in drive.iterdir() if ".shards-" in p.name], "shard folder left behind"


def test_a_shard_that_fails_twice_stops_the_run_and_writes_nothing(drive):
    out = drive / "failed.mcap"
    res = driver("complete", drive / "drive.mcap", out, "--shards", 3, *FLAGS, "--inject-failure", "2:2")
    assert res.returncode == 1, res.stderr
    assert "shard 2 (scans 26..40) failed (2 attempts)" in res.stderr, res.stderr
    assert "no output written" in res.stderr
    assert not out.exists()
    assert not [p for p in drive.iterdir() if ".shards-" in p.name or p.name.startswith("failed")]


def test_the_driver_refuses_flags_it_sets_itself(drive):
    res = driver("complete", drive / "drive.mcap", drive / "x.mcap", "--shards", 2, "--scans", "0..3")
    assert res.returncode != 0 and "the driver sets it for each shard" in res.stderr, res.stderr


def test_a_flag_the_stage_refuses_is_not_retried_and_its_error_is_shown(drive):
    res = driver("complete", drive / "drive.mcap", drive / "y.mcap", "--shards", 2, "--bogus")
    assert res.returncode == 1, res.stderr
    assert "failed (1 attempt)" in res.stderr and "unexpected argument '--bogus'" in res.stderr, res.stderr
    assert not (drive / "y.mcap").exists()
