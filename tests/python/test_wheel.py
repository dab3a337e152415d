"""The wheel (scripts/build-wheel.sh): `pip install` of it into a fresh venv, with no lidar-mcap
on PATH, gives a `lidar-mcap` command that is the cargo-built binary itself, so it behaves like
it: the same bytes written, the same stdout, stderr and exit codes (a bad flag, a closed pipe,
Ctrl-C), and the hostile-input table of tests/hostile/ passes against it. `import lidar_mcap`
works in that venv too."""
import os
import shutil
import signal
import subprocess
import time

import pytest

from conftest import ROOT, binary, clean_env, run


@pytest.fixture(scope="module")
def installed(wheel_venv):
    """The `lidar-mcap` command pip installed into the wheel's venv."""
    exe = wheel_venv / "bin" / "lidar-mcap"
    assert exe.is_file() and os.access(exe, os.X_OK), "pip did not install an executable lidar-mcap"
    return exe


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """A 6-scan simulated drive, ingested (small scans: 700 azimuth steps)."""
    d = tmp_path_factory.mktemp("wheel-drive")
    run("simulate", d / "sim", "--frames", "6", "--seed", "5", "--azimuth-steps", "700")
    run("ingest", "semantickitti", d / "sim", "--sequence", "00", "-o", d / "drive.mcap")
    return d


def both(installed, *args, **kw):
    """Runs `args` with the cargo binary and with the installed command (in an environment that
    finds nothing else); returns both CompletedProcesses (bytes)."""
    cargo = subprocess.run([binary(), *map(str, args)], capture_output=True, **kw)
    wheel = subprocess.run([str(installed), *map(str, args)], capture_output=True, env=clean_env(), **kw)
    return cargo, wheel


def test_the_installed_command_is_the_cargo_binary(wheel_venv, installed):
    assert shutil.which("lidar-mcap", path=clean_env()["PATH"]) is None, "a lidar-mcap on PATH"
    found = shutil.which("lidar-mcap", path=os.pathsep.join([str(wheel_venv / "bin"), clean_env()["PATH"]]))
    assert found == str(installed)
    # The file itself, not a wrapper: signals, exit codes and pipes are the binary's own.
    assert installed.read_bytes() == open(binary(), "rb").read()


def test_version_and_a_bad_flag_match(installed):
    cargo, wheel = both(installed, "--version")
    assert wheel.returncode == cargo.returncode == 0
    assert wheel.stdout == cargo.stdout and wheel.stdout.startswith(b"lidar-mcap ")
    cargo, wheel = both(installed, "info", "--bogus")
    assert wheel.returncode == cargo.returncode == 2
    assert wheel.stderr == cargo.stderr and b"--bogus" in wheel.stderr
    assert wheel.stdout == cargo.stdout == b""


def test_complete_writes_the_same_bytes(installed, drive):
    outs = drive / "cargo.mcap", drive / "wheel.mcap"
    cargo, wheel = (subprocess.run([exe, "complete", drive / "drive.mcap", out, "--steps", "1", "--limit", "1"],
                                   capture_output=True, env=env)
                    for exe, out, env in ((binary(), outs[0], None), (installed, outs[1], clean_env())))
    assert cargo.returncode == wheel.returncode == 0, wheel.stderr.decode()
    assert wheel.stdout == cargo.stdout
    assert outs[1].read_bytes() == outs[0].read_bytes()


def test_a_closed_pipe_is_not_an_error(installed):
    """stdout is a pipe whose reader is gone before the first write (`lidar-mcap info --help |
    head -0`, without the race): exit 0, nothing on stderr, no panic, for both."""
    results = []
    for exe, env in ((binary(), None), (installed, clean_env())):
        r, w = os.pipe()
        os.close(r)
        try:
            res = subprocess.run([exe, "info", "--help"], stdout=w, stderr=subprocess.PIPE, env=env)
        finally:
            os.close(w)
        results.append((res.returncode, res.stderr))
    assert results[0] == results[1]
    code, stderr = results[1]
    assert code == 0 and b"panicked" not in stderr, stderr.decode()


def test_ctrl_c_ends_both_the_same_way(installed, drive):
    """SIGINT while `complete` writes: the process dies of the signal and the destination does not
    appear (the stage writes a .partial and renames it only when done)."""
    outcome = []
    for exe, env, name in ((binary(), None, "int-cargo"), (installed, clean_env(), "int-wheel")):
        out = drive / name / "out.mcap"
        out.parent.mkdir()
        # SIGINT's default action, as at a terminal: a test run started in the background (a
        # non-interactive `cmd &`) inherits SIGINT ignored, and exec keeps it ignored.
        proc = subprocess.Popen([exe, "complete", drive / "drive.mcap", out, "--steps", "8"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        start = time.time()
        while not any(".partial" in p.name for p in out.parent.iterdir()):
            assert proc.poll() is None and time.time() - start < 60, "no .partial appeared"
            time.sleep(0.005)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        outcome.append((proc.returncode, out.exists(), b"panicked" in err))
    assert outcome[0] == outcome[1] == (-signal.SIGINT, False, False), outcome


def test_import_lidar_mcap_from_the_wheel(wheel_venv):
    py = wheel_venv / "bin" / "python"
    res = subprocess.run([py, "-c", "import lidar_mcap, lidar_mcap._native as n; print(lidar_mcap.__file__, n.__file__)"],
                         capture_output=True, text=True, env=clean_env(), cwd="/")
    assert res.returncode == 0, res.stderr
    assert all(p.startswith(str(wheel_venv)) for p in res.stdout.split()), res.stdout


@pytest.mark.skipif(shutil.which("cargo") is None, reason="cargo is not installed")
def test_the_hostile_input_table_passes_against_the_installed_command(installed):
    """tests/hostile/ (malformed inputs, odd targets, closed pipes, full disks, killed stages)
    with LIDAR_MCAP_BIN naming the installed command; about 30 s once cargo test has built it."""
    env = dict(os.environ, LIDAR_MCAP_BIN=str(installed))
    res = subprocess.run(["cargo", "test", "--release", "--test", "tests", "hostile::"],
                         capture_output=True, text=True, env=env, cwd=ROOT, timeout=1200)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    assert "test result: ok" in res.stdout and " 0 passed" not in res.stdout, res.stdout[-2000:]
