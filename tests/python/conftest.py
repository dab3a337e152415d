"""Shared fixtures: the lidar-mcap binary, the shared real scans, and a session-scoped ingest."""
import os
import pathlib
import shutil
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
REAL = ROOT.parent / "shared" / "data" / "semantickitti-real"


def binary():
    return os.environ.get("LIDAR_MCAP_BIN", str(ROOT / "target" / "release" / "lidar-mcap"))


def run(*args, check=True):
    res = subprocess.run([binary(), *map(str, args)], capture_output=True, text=True)
    if check and res.returncode != 0:
        raise AssertionError(f"lidar-mcap {' '.join(map(str, args))} failed:\n{res.stderr}")
    return res


@pytest.fixture(scope="session")
def real_root():
    return REAL


@pytest.fixture(scope="session")
def real_mcap(tmp_path_factory):
    out = tmp_path_factory.mktemp("real") / "real.mcap"
    run("ingest", "semantickitti", REAL, "--sequence", "00", "--frames", "0..6", "--allow-missing-labels", "-o", out)
    return out


def rerun_verifies(mcap, rrd):
    """Converts `mcap` to `rrd` with `rerun mcap convert` and checks it with `rerun rrd verify`;
    skips where rerun-sdk is not installed (tests/run.sh installs it)."""
    exe = shutil.which("rerun")
    if exe is None:
        pytest.skip("rerun-sdk is not installed (tests/run.sh installs it)")
    res = subprocess.run([exe, "mcap", "convert", str(mcap), "-o", str(rrd)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    res = subprocess.run([exe, "rrd", "verify", str(rrd)], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    return rrd
