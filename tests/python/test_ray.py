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


# Finding the binary: each task resolves it on its own node (--binary, $LIDAR_MCAP_BIN, the
# wheel's command next to the task's Python, PATH), and the driver does the same for itself.

def _fake(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"#!/bin/sh\necho {text}\n")
    path.chmod(0o755)
    return path


@pytest.fixture
def nowhere(tmp_path, monkeypatch):
    """A process that finds no lidar-mcap: no $LIDAR_MCAP_BIN, an empty PATH, and a Python whose
    bin folder holds none."""
    from lidar_mcap import ray as driver_module
    monkeypatch.delenv("LIDAR_MCAP_BIN", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    monkeypatch.setattr(sys, "executable", str(tmp_path / "venv" / "bin" / "python"))
    return driver_module


def test_a_task_without_binary_uses_LIDAR_MCAP_BIN(nowhere, tmp_path, monkeypatch):
    monkeypatch.setenv("LIDAR_MCAP_BIN", binary())
    assert nowhere.resolve_binary() == os.path.realpath(binary())
    # The task body itself, as a Ray worker runs it: `lidar-mcap --version` with that binary.
    log = tmp_path / "task.log"
    report = nowhere._run_stage(["--version"], str(log), 1, None)
    assert report["node"] == os.uname().nodename and log.read_text().count("attempt") == 1
    # --binary comes first; a $LIDAR_MCAP_BIN that is no executable is an error, not skipped.
    other = _fake(tmp_path / "given" / "lidar-mcap", "given")
    assert nowhere.resolve_binary(str(other)) == str(other)
    monkeypatch.setenv("LIDAR_MCAP_BIN", str(tmp_path / "missing"))
    with pytest.raises(nowhere.BinaryNotFound, match="LIDAR_MCAP_BIN .*missing: not an executable"):
        nowhere.resolve_binary()


def test_a_task_falls_back_to_the_command_next_to_its_python_then_PATH(nowhere, tmp_path, monkeypatch):
    with pytest.raises(nowhere.BinaryNotFound, match="lidar-mcap binary not found on"):
        nowhere.resolve_binary()
    on_path = _fake(tmp_path / "empty" / "lidar-mcap", "path")
    assert nowhere.resolve_binary() == str(on_path)
    venv = _fake(tmp_path / "venv" / "bin" / "lidar-mcap", "venv")  # the wheel's command
    assert nowhere.resolve_binary() == str(venv), "the command beside the task's Python comes before PATH"


def test_a_task_that_finds_no_binary_fails_once_with_the_reason(nowhere, tmp_path):
    with pytest.raises(nowhere.BinaryNotFound, match="not found on"):
        nowhere._run_stage(["--version"], str(tmp_path / "task.log"), 1, None)


@pytest.mark.parametrize("text, says", [("{bad", "not JSON"), ('["x.whl"]', "a JSON object is needed")])
def test_a_runtime_env_that_is_no_json_object_exits_2(drive, text, says):
    res = driver("--runtime-env", text, "complete", drive / "drive.mcap", drive / "z.mcap", "--shards", 2)
    assert res.returncode == 2, res.stderr
    assert "argument --runtime-env" in res.stderr and says in res.stderr, res.stderr
    assert not (drive / "z.mcap").exists()


@pytest.mark.parametrize("flags, says", [
    (["complete", "IN", "OUT", "--shards", "0"], "argument --shards: 0 is outside its range 1..=100000"),
    (["--retries", "-1", "complete", "IN", "OUT", "--shards", "2"], "argument --retries"),
    (["--retries", "11", "complete", "IN", "OUT", "--shards", "2"], "argument --retries"),
    (["--cpus-per-task", "0", "complete", "IN", "OUT", "--shards", "2"], "argument --cpus-per-task"),
    (["--cpus-per-task", "nan", "complete", "IN", "OUT", "--shards", "2"], "argument --cpus-per-task"),
    (["--threads", "1000", "complete", "IN", "OUT", "--shards", "2"], "argument --threads"),
    (["--num-cpus", "0", "complete", "IN", "OUT", "--shards", "2"], "argument --num-cpus"),
])
def test_numbers_outside_their_range_exit_2(drive, flags, says):
    """Every number of the driver has a range (its --help states it), enforced by the parser."""
    out = drive / "range.mcap"
    flags = [drive / "drive.mcap" if f == "IN" else out if f == "OUT" else f for f in flags]
    env = dict(os.environ, LIDAR_MCAP_BIN=binary(), PYTHONPATH=str(ROOT / "python"))
    res = subprocess.run([sys.executable, "-m", "lidar_mcap.ray", *map(str, flags)],
                         capture_output=True, text=True, env=env, timeout=60)
    assert res.returncode == 2 and says in res.stderr, res.stderr
    assert not out.exists()


def test_the_help_states_every_numbers_range():
    env = dict(os.environ, PYTHONPATH=str(ROOT / "python"))
    top = subprocess.run([sys.executable, "-m", "lidar_mcap.ray", "--help"], capture_output=True,
                         text=True, env=env).stdout
    sub = subprocess.run([sys.executable, "-m", "lidar_mcap.ray", "complete", "--help"],
                         capture_output=True, text=True, env=env).stdout
    import re

    # An option's entry: from its line ("  --flag ...") to the next option's.
    entries = re.split(r"\n  (?=-)", top + sub)
    for flag in ["--num-cpus", "--cpus-per-task", "--threads", "--retries", "--shards"]:
        entry = next(e for e in entries if e.startswith(flag + " "))
        assert "Range:" in entry, entry


def test_more_shards_than_scans_warns_and_runs_one_scan_each(drive, tmp_path):
    small = tmp_path / "small.mcap"
    run("ingest", "semantickitti", drive / "sim", "--sequence", "00", "--frames", "0..2", "-o", small)
    res = driver("complete", small, tmp_path / "o.mcap", "--shards", 5, *FLAGS)
    assert res.returncode == 0, res.stderr
    assert "warning: --shards 5 is more than the 2 scans" in res.stderr, res.stderr
    unsharded = tmp_path / "u.mcap"
    run("complete", small, unsharded, *FLAGS)
    assert (tmp_path / "o.mcap").read_bytes() == unsharded.read_bytes()


def test_from_the_wheel_venv_with_nothing_but_pip(wheel_venv, drive):
    """`python -m lidar_mcap.ray complete --shards 3` with the wheel's Python, no --binary, no
    $LIDAR_MCAP_BIN and no lidar-mcap on PATH: the tasks and the driver find the wheel's command,
    and the output is the unsharded run's file byte for byte. The runtime env is passed through
    (`env_vars`) to show it reaches the tasks."""
    from conftest import clean_env
    out = drive / "wheel-ray.mcap"
    res = subprocess.run(
        [wheel_venv / "bin" / "python", "-m", "lidar_mcap.ray", "--num-cpus", "2", "--json",
         "--runtime-env", '{"env_vars": {"RAYON_NUM_THREADS": "1"}}',
         "complete", drive / "drive.mcap", out, "--shards", "3", *FLAGS],
        capture_output=True, text=True, env=clean_env(), cwd=drive, timeout=900)
    assert res.returncode == 0, res.stderr
    assert [s["scans"] for s in json.loads(res.stdout)["shards"]] == ["0..13", "13..26", "26..40"]
    assert out.read_bytes() == (drive / "full.mcap").read_bytes()
