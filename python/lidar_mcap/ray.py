"""Run lidar-mcap's stages on a Ray cluster: one Ray task per shard or sequence.

    python -m lidar_mcap.ray complete IN.mcap OUT.mcap --shards N [--address ADDR] [complete flags]
    python -m lidar_mcap.ray ingest semantickitti ROOT --sequences 00,01 -o OUTDIR [ingest flags]
    python -m lidar_mcap.ray map IN.mcap [IN.mcap ...] -o OUTDIR [map flags]

`complete` splits the input's scans into N contiguous shards, runs `lidar-mcap complete IN
SHARD --scans A..B --new-channels-only` in one task per shard, then `lidar-mcap merge` writes
OUT: the file the unsharded `complete IN OUT` writes, byte for byte. `ingest` runs one task per
sequence, `map` one per input. Flags this driver does not know go to the stage unchanged
(`--steps 8 --seed 0 --model X.safetensors`).

Ray does the scheduling and the retries: `ray.init()` starts a local Ray on this machine unless
`--address` names a cluster. A task that fails (the stage exits non-zero, or its worker dies) is
retried once; a shard that fails twice stops the run with its error, and no output is written.
Tasks pass file paths, so every node must see the input and the output folder at the same paths
(shared storage); no cloud data crosses Ray's object store.

Each task finds the lidar-mcap binary on its own node: `--binary` (a path every node sees), else
that node's `$LIDAR_MCAP_BIN`, else the `lidar-mcap` command installed with this package (the
wheel's, next to the task's Python: `--runtime-env '{"pip": ["/shared/lidar_mcap-….whl"]}'`
installs it on every node), else `lidar-mcap` on PATH. The driver finds its own the same way for
its `info` and `merge` calls.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# The line each attempt of a task starts its log with (the driver counts them).
_ATTEMPT = "--- lidar-mcap.ray attempt"

# Flags the driver sets itself for each `complete` shard.
_SHARD_FLAGS = ("--scans", "--new-channels-only", "--limit", "--accumulate")


class BinaryNotFound(RuntimeError):
    """No lidar-mcap binary on this node: the same on every attempt, not retried."""


def _executable(path: str | Path | None) -> bool:
    return bool(path) and os.path.isfile(path) and os.access(path, os.X_OK)


def resolve_binary(given: str | None = None) -> str:
    """The lidar-mcap binary of this process's machine, as an absolute path. In order:
    `given` (--binary), `$LIDAR_MCAP_BIN`, the `lidar-mcap` installed next to this Python (the
    command the wheel puts in its venv's bin folder, which need not be on PATH: a Ray worker's
    runtime-env venv), then `lidar-mcap` on PATH. A `given` or `$LIDAR_MCAP_BIN` that is not an
    executable file is an error, never skipped. Every task calls it on its own node."""
    for name, path in (("--binary", given), ("$LIDAR_MCAP_BIN", os.environ.get("LIDAR_MCAP_BIN"))):
        if path:
            if not _executable(path):
                raise BinaryNotFound(f"{name} {path}: not an executable file on {os.uname().nodename}")
            return str(Path(path).resolve())
    for path in (Path(sys.executable).parent / "lidar-mcap", shutil.which("lidar-mcap")):
        if _executable(path):
            return str(Path(path).resolve())
    raise BinaryNotFound(
        f"lidar-mcap binary not found on {os.uname().nodename} (Python {sys.executable}): install "
        "the wheel (pip install lidar_mcap-….whl, or --runtime-env '{\"pip\": [\"WHEEL\"]}' on a "
        "cluster), pass --binary PATH (the same path on every node) or set LIDAR_MCAP_BIN"
    )


def _runtime_env(text: str) -> dict:
    """--runtime-env: Ray's runtime environment as a JSON object."""
    try:
        env = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"not JSON ({e}): {text!r}") from None
    if not isinstance(env, dict):
        raise argparse.ArgumentTypeError(f"a JSON object is needed ({{\"pip\": [...]}}), got {text!r}")
    return env


def _ranged(kind, low, high=None):
    """An argparse type: a `kind` (int or float) in low..=high (no upper bound when None); a
    value outside is a usage error (exit 2) naming the range."""
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if value != value or value < low or (high is not None and value > high):  # NaN too
            bound = f"{low}..={high}" if high is not None else f">= {low}"
            raise argparse.ArgumentTypeError(f"{text} is outside its range {bound}")
        return value
    return parse


# The most shards and threads asked of one run: far beyond any cluster the driver was tested on,
# and a typo's 10 million tasks would swamp Ray's scheduler before the first failure.
_MAX_SHARDS = 100_000
_MAX_THREADS = 256


def _scan_count(exe: str, mcap: Path, topic: str) -> int:
    res = subprocess.run([exe, "info", "--json", str(mcap)], capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(res.stderr.strip())
    info = json.loads(res.stdout)
    return sum(c["messages"] for c in info["channels"] if c["topic"] == topic)


def shard_ranges(scans: int, shards: int) -> list[tuple[int, int]]:
    """`shards` contiguous ranges covering 0..scans, sizes differing by at most one."""
    shards = max(1, min(shards, scans))
    bounds = [scans * i // shards for i in range(shards + 1)]
    return [(a, b) for a, b in zip(bounds, bounds[1:])]


def _flag_value(args: list[str], flag: str, default: str) -> str:
    for i, a in enumerate(args):
        if a == flag and i + 1 < len(args):
            return args[i + 1]
        if a.startswith(flag + "="):
            return a.split("=", 1)[1]
    return default


class StageFailed(RuntimeError):
    """The stage exited non-zero: retried (a node may have run out of disk or memory)."""


class UsageError(RuntimeError):
    """The stage refused its flags (exit status 2): the same on every attempt, not retried."""


def _error_lines(log: str) -> str:
    """The stage's error (its `error:` line and what follows) or, failing that, its last lines."""
    lines = Path(log).read_text(errors="replace").strip().splitlines()
    lines = [x for x in lines if not x.startswith(_ATTEMPT)]
    for i in range(len(lines) - 1, -1, -1):
        if lines[i].startswith("error"):
            return "\n".join(lines[i:i + 8])
    return "\n".join(lines[-8:])


def _run_stage(args: list[str], log: str, threads: int, inject: str | None, binary: str | None = None) -> dict:
    """Runs `lidar-mcap ARGS` with the binary `resolve_binary(binary)` finds on this node; the
    body of every Ray task. Raises with the log's tail when the command fails, so Ray retries it.
    `inject` (tests only) is a marker-file prefix: while fewer than the wanted markers exist, the
    task kills its command mid-run and its own worker."""
    env = dict(os.environ)
    env.setdefault("RAYON_NUM_THREADS", str(threads))
    start = time.time()
    with open(log, "ab") as err:
        err.write(f"{_ATTEMPT} on {os.uname().nodename}, pid {os.getpid()}\n".encode())
        err.flush()
        argv = [resolve_binary(binary), *args]
        proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err, env=env)
        if inject:
            prefix, times = inject.rsplit(":", 1)
            attempt = sum(1 for p in Path(prefix).parent.glob(Path(prefix).name + "*"))
            if attempt < int(times):
                Path(f"{prefix}{attempt}").touch()
                time.sleep(1.0)  # mid-run: the stage has started writing its .partial
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                os._exit(1)  # the worker dies: a system failure, which Ray retries
        peak = _wait_peak_rss(proc)
    seconds = time.time() - start
    if proc.returncode != 0:
        kind = UsageError if proc.returncode == 2 else StageFailed
        raise kind(f"{' '.join(argv[:3])} … exited {proc.returncode}:\n{_error_lines(log)}")
    return {"seconds": seconds, "peak_rss_mib": peak, "node": os.uname().nodename}


def _wait_peak_rss(proc) -> float:
    """Waits for `proc`; returns its peak RSS in MiB, polled from /proc/PID/status (VmHWM). A
    child's `ru_maxrss` would not do: Linux carries the peak of the process it was spawned from
    (here the Ray worker, over 100 MiB) across exec."""
    peak = 0
    status = Path(f"/proc/{proc.pid}/status")
    while proc.poll() is None:
        try:
            for line in status.read_text().splitlines():
                if line.startswith("VmHWM:"):
                    peak = max(peak, int(line.split()[1]))
        except (OSError, ValueError):
            pass
        time.sleep(0.05)
    return peak / 1024.0


def _run_tasks(ray, jobs: list[dict], a) -> list[dict]:
    """One Ray task per job (`lidar-mcap ARGS`, with the binary each task finds on its node from
    `a.binary`); returns the results in job order, or raises the first job's error that failed
    after its retries (the other tasks are cancelled)."""
    task = ray.remote(_run_stage).options(
        num_cpus=a.cpus_per_task, max_retries=a.retries, retry_exceptions=[StageFailed]
    )
    refs = {task.remote(j["args"], j["log"], a.threads, j.get("inject"), a.binary): i
            for i, j in enumerate(jobs)}
    results: list[dict | None] = [None] * len(jobs)
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        i = refs[done[0]]
        try:
            results[i] = ray.get(done[0])
        except Exception as e:  # RayTaskError, WorkerCrashedError: retries are spent
            for ref in pending:
                ray.cancel(ref, force=True)
            attempts = Path(jobs[i]["log"]).read_text(errors="replace").count(_ATTEMPT)
            cause = getattr(e, "cause", None) or e  # a RayTaskError wraps the task's exception
            raise RuntimeError(
                f"{jobs[i]['name']} failed ({attempts} attempt{'s' if attempts != 1 else ''}): {cause}"
            ) from None
        r = results[i]
        r["attempts"] = Path(jobs[i]["log"]).read_text(errors="replace").count(_ATTEMPT)
        again = f", after {r['attempts'] - 1} retr{'y' if r['attempts'] == 2 else 'ies'}" if r["attempts"] > 1 else ""
        print(
            f"{jobs[i]['name']} done ({len(jobs) - len(pending)}/{len(jobs)}): "
            f"{r['seconds']:.1f} s, peak RSS {r['peak_rss_mib']:.0f} MiB on {r['node']}{again}",
            file=sys.stderr,
        )
    return results  # type: ignore[return-value]


def _check_complete(a, rest: list[str], exe: str) -> int:
    """Refuses what would fail only after Ray has started; returns the input's scan count."""
    for flag in _SHARD_FLAGS:
        if any(x == flag or x.startswith(flag + "=") for x in rest):
            raise SystemExit(f"{flag}: the driver sets it for each shard; leave it out")
    src, out = Path(a.input).resolve(), Path(a.output).resolve()
    if out == src:
        raise SystemExit(f"{out}: the output is the input")
    topic = _flag_value(rest, "--topic", "/velodyne/points")
    scans = _scan_count(exe, src, topic)
    if scans == 0:
        raise SystemExit(f"{src}: no messages on {topic} in its summary (choose the topic with --topic)")
    if a.shards > scans:
        print(f"warning: --shards {a.shards} is more than the {scans} scans on {topic}: "
              f"running {scans} shards of one scan each", file=sys.stderr)
    return scans


def _complete(ray, a, rest: list[str], exe: str, scans: int) -> dict:
    src, out = Path(a.input).resolve(), Path(a.output).resolve()
    ranges = shard_ranges(scans, a.shards)
    inject = None
    if a.inject_failure:  # SHARD[:TIMES]
        k, _, times = a.inject_failure.partition(":")
        inject = (int(k), int(times or 1))
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}.shards-", dir=out.parent))
    try:
        jobs = []
        for k, (lo, hi) in enumerate(ranges):
            shard = work / f"shard-{k:04d}.mcap"
            jobs.append({
                "name": f"shard {k} (scans {lo}..{hi})",
                "args": ["complete", str(src), str(shard), "--scans", f"{lo}..{hi}", "--new-channels-only", *rest],
                "log": str(work / f"shard-{k:04d}.log"),
                "shard": str(shard),
                "inject": f"{work}/inject-{k}-:{inject[1]}" if inject and inject[0] == k else None,
            })
        t0 = time.time()
        results = _run_tasks(ray, jobs, a)
        stage_seconds = time.time() - t0
        t1 = time.time()
        res = subprocess.run([exe, "merge", str(src), *[j["shard"] for j in jobs], "-o", str(out)],
                             capture_output=True, text=True)
        if res.returncode != 0:
            raise RuntimeError(res.stderr.strip())
        merge_seconds = time.time() - t1
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return {
        "stage": "complete", "input": str(src), "output": str(out), "scans": scans,
        "shards": [{"scans": f"{lo}..{hi}", **r} for (lo, hi), r in zip(ranges, results)],
        "stage_seconds": stage_seconds, "merge_seconds": merge_seconds,
    }


def _per_file(ray, a, jobs: list[dict]) -> dict:
    """Runs independent jobs that each write one output; outputs are staged and moved into place
    only when every job succeeded."""
    outdir = Path(a.output).resolve()
    outdir.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".lidar-mcap-ray-", dir=outdir))
    try:
        for j in jobs:
            j["args"] = [str(work / j["out"]) if x == "{OUT}" else x for x in j["args"]]
            j["log"] = str(work / (j["out"] + ".log"))
        t0 = time.time()
        results = _run_tasks(ray, jobs, a)
        try:
            for j in jobs:
                os.replace(work / j["out"], outdir / j["out"])
        except OSError as e:
            raise RuntimeError(f"moving the outputs into {outdir}: {e}") from None
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return {
        "stage": a.stage, "outputs": [str(outdir / j["out"]) for j in jobs],
        "tasks": [{"name": j["name"], **r} for j, r in zip(jobs, results)],
        "stage_seconds": time.time() - t0,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lidar_mcap.ray", description=__doc__.split("\n\n")[0])
    p.add_argument("--address", help="Ray cluster address (default: start a local Ray)")
    p.add_argument("--num-cpus", type=_ranged(int, 1, 4096),
                   help="CPUs of the local Ray (default: all). Range: 1..=4096")
    p.add_argument("--cpus-per-task", type=_ranged(float, 0.01, 4096), default=1,
                   help="Ray CPUs each task asks for (default 1). Range: 0.01..=4096")
    p.add_argument("--threads", type=_ranged(int, 1, _MAX_THREADS),
                   help=f"threads per stage process (default: --cpus-per-task). Range: 1..={_MAX_THREADS}")
    p.add_argument("--retries", type=_ranged(int, 0, 10), default=1,
                   help="retries of a failed task (default 1). Range: 0..=10")
    p.add_argument("--binary", help="the lidar-mcap binary, at this path on every node (default: each "
                   "node's $LIDAR_MCAP_BIN, then the wheel's lidar-mcap next to its Python, then PATH)")
    p.add_argument("--runtime-env", type=_runtime_env, metavar="JSON",
                   help="Ray's runtime environment for the tasks, a JSON object: "
                   "'{\"pip\": [\"/shared/dist/lidar_mcap-0.1.0-cp39-abi3-linux_x86_64.whl\"]}' "
                   "installs the wheel (module and command) on every node")
    p.add_argument("--json", action="store_true", help="print the run's timings as JSON on stdout")
    sub = p.add_subparsers(dest="stage", required=True)
    c = sub.add_parser("complete", help="one task per shard of the scans, then merge")
    c.add_argument("input")
    c.add_argument("output")
    c.add_argument("--shards", type=_ranged(int, 1, _MAX_SHARDS), required=True,
                   help=f"shards of the scans, one task each (at most the scan count). Range: 1..={_MAX_SHARDS}")
    c.add_argument("--inject-failure", help=argparse.SUPPRESS)  # tests: SHARD[:TIMES]
    i = sub.add_parser("ingest", help="one task per sequence")
    i.add_argument("layout", choices=["semantickitti", "kitti360"])
    i.add_argument("root")
    i.add_argument("--sequences", required=True, help="comma-separated sequence names")
    i.add_argument("-o", "--output", required=True, help="output folder (SEQ.mcap each)")
    m = sub.add_parser("map", help="one task per input")
    m.add_argument("inputs", nargs="+")
    m.add_argument("-o", "--output", required=True, help="output folder (STEM-map.mcap each)")
    a, rest = p.parse_known_args(argv)
    if a.threads is None:
        a.threads = max(1, int(a.cpus_per_task))
    if a.binary:  # tasks run in Ray's own working folder: a relative path would not hold there
        a.binary = os.path.abspath(a.binary)
    try:
        exe = resolve_binary(a.binary)
    except BinaryNotFound as e:
        raise SystemExit(f"error: {e}") from None
    scans = 0
    if a.stage == "complete":
        scans = _check_complete(a, rest, exe)
    else:
        # Each task writes OUTDIR/NAME: two tasks with one name would overwrite each other.
        names = [f"{s}.mcap" for s in a.sequences.split(",")] if a.stage == "ingest" \
            else [f"{Path(x).stem}-map.mcap" for x in a.inputs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise SystemExit(f"two tasks would write {', '.join(dup)}: give each sequence or input once, with distinct names")
        if a.stage == "ingest" and not any(x == "--threads" or x.startswith("--threads=") for x in rest):
            rest = [*rest, "--threads", str(a.threads)]
    try:
        import ray
    except ImportError:
        raise SystemExit("Ray is not installed: pip install 'ray>=2.9' (or pip install 'lidar-mcap[ray]')")
    # Ray prints its own news (a worker died, a task is retried) on stdout: while Ray runs,
    # stdout is stderr, so that stdout carries the --json report alone.
    sys.stdout.flush()
    stdout = os.dup(1)
    os.dup2(2, 1)
    if a.address:
        ray.init(address=a.address, runtime_env=a.runtime_env)
    else:
        ray.init(num_cpus=a.num_cpus, include_dashboard=False, runtime_env=a.runtime_env)
    try:
        if a.stage == "complete":
            report = _complete(ray, a, rest, exe, scans)
        elif a.stage == "ingest":
            root = str(Path(a.root).resolve())
            report = _per_file(ray, a, [
                {"name": f"sequence {s}", "out": f"{s}.mcap",
                 "args": ["ingest", a.layout, root, "--sequence", s, "-o", "{OUT}", *rest]}
                for s in a.sequences.split(",")
            ])
        else:
            report = _per_file(ray, a, [
                {"name": f"map {x}", "out": f"{Path(x).stem}-map.mcap",
                 "args": ["map", str(Path(x).resolve()), "{OUT}", *rest]}
                for x in a.inputs
            ])
    except RuntimeError as e:
        print(f"error: {e}\nno output written", file=sys.stderr)
        return 1
    finally:
        ray.shutdown()
        sys.stdout.flush()
        os.dup2(stdout, 1)
    if a.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"{a.stage}: done in {report['stage_seconds']:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
