"""Shared fixtures: the lidar-mcap binary, the shared real scans, a session-scoped ingest, and a
fresh venv with the project's wheel installed."""
import os
import pathlib
import shutil
import subprocess
import sys
import sysconfig

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
REAL = ROOT.parent / "shared" / "data" / "semantickitti-real"


def binary():
    return os.environ.get("LIDAR_MCAP_BIN", str(ROOT / "target" / "release" / "lidar-mcap"))


def load_bench(name):
    """`benches/NAME.py` as a module, to test its functions (the benches are scripts, not a
    package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "benches" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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


def clean_env(**extra):
    """The environment of a process that must find lidar-mcap and lidar_mcap only where a wheel
    installed them: no $LIDAR_MCAP_BIN, no PYTHONPATH, no PATH folder holding a `lidar-mcap`."""
    env = {k: v for k, v in os.environ.items() if k not in ("LIDAR_MCAP_BIN", "PYTHONPATH")}
    dirs = [d for d in env.get("PATH", "").split(os.pathsep) if d and not os.path.exists(os.path.join(d, "lidar-mcap"))]
    env["PATH"] = os.pathsep.join(dirs)
    env.update(extra)
    return env


@pytest.fixture(scope="session")
def wheel_venv(tmp_path_factory):
    """A fresh venv (`python -m venv`) with $LIDAR_MCAP_WHEEL installed by `pip install --no-deps
    --no-index`: its bin/ has the wheel's `lidar-mcap` and its site-packages `lidar_mcap`. Its
    Python dependencies (numpy; ray, mcap for the tests) come from this test environment through
    a .pth file instead of a download. Skips where LIDAR_MCAP_WHEEL is unset (tests/run.sh sets
    it: scripts/build-wheel.sh builds the wheel)."""
    wheel = os.environ.get("LIDAR_MCAP_WHEEL")
    if not wheel:
        pytest.skip("LIDAR_MCAP_WHEEL is not set (tests/run.sh builds the wheel with scripts/build-wheel.sh)")
    assert pathlib.Path(wheel).is_file(), f"LIDAR_MCAP_WHEEL={wheel}: no such file"
    venv = tmp_path_factory.mktemp("wheel") / "venv"
    subprocess.run([sys.executable, "-m", "venv", venv], check=True)
    py = venv / "bin" / "python"
    assert shutil.which("lidar-mcap", path=clean_env()["PATH"]) is None
    res = subprocess.run([py, "-m", "pip", "install", "-q", "--no-deps", "--no-index",
                          "--disable-pip-version-check", wheel], capture_output=True, text=True, env=clean_env())
    assert res.returncode == 0, res.stderr
    site = subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                          capture_output=True, text=True, check=True).stdout.strip()
    pathlib.Path(site, "_test_environment.pth").write_text(sysconfig.get_path("purelib") + "\n")
    return venv
