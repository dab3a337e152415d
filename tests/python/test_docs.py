"""The README and docs/ stay true: every ```bash block is run or skipped for a stated reason,
every relative link and #anchor resolves, and no table row of the README before the split into
docs/ (306886d) is lost.

A block is named by its file and its first non-empty line (`README.md: lidar-mcap info 00.mcap
# table`). A block in neither RUN nor SKIP fails the test: add it to one of them. A block in RUN
runs with `bash -euo pipefail` in a fresh folder where `lidar-mcap` is $LIDAR_MCAP_BIN, `../shared`
is the shared data, `models/`, `fixtures/`, `tests/`, `benches/`, `scripts/` and `viewer/` are the
repository's, `.venv/bin/python` is this Python, and the files it names as needs are made once
per session (the six real KITTI frames ingested and mapped; two of them completed at one step
and written as a rosbag2 log).
"""
import os
import pathlib
import re
import shutil
import subprocess
import sys

import pytest

from conftest import REAL, ROOT, binary, run

DOCS = [ROOT / "README.md", ROOT / "ARCHITECTURE.md", *sorted((ROOT / "docs").glob("*.md"))]

# key → the files the block needs in its folder, made by `prerequisites`: a name, or
# {name in the folder: prerequisite} (the `-2` files hold the first two scans only, to keep the
# completions quick).
RUN = {
    "README.md: lidar-mcap ingest semantickitti ../shared/data/semantickitti-real --sequence 00 --frames 0..6 \\": [],
    "README.md: lidar-mcap info 00.mcap             # table": ["00.mcap"],
    "README.md: lidar-mcap map 00.mcap 00-map.mcap --radius 50": ["00.mcap"],
    "README.md: lidar-mcap simulate sim --layout semantickitti --sequence 00 --frames 5 --seed 7": [],
    "README.md: lidar-mcap complete 00-map.mcap 00-completed.mcap                # embedded student (2 samples × 4 steps, w = 2 at t ≤ 375) + refiner": {"00-map.mcap": "00-map-2.mcap"},
    "README.md: lidar-mcap complete 00-map.mcap shard-0.mcap --scans 0..3 --new-channels-only --steps 1": ["00-map.mcap"],
    "README.md: lidar-mcap plot-log models/lite-refiner.loss.csv -o refiner.loss.png": [],
    "README.md: lidar-mcap eval 00-completed.mcap --prediction /velodyne/points --prediction /completion/coarse \\": {"00-completed.mcap": "00-completed-2.mcap"},
    "README.md: lidar-mcap map drive.mcap drive-map.mcap --topic /kitti/velodyne_points   # a ROS 2 log (tf2: world, else map, else odom)": {"drive.mcap": "drive-2.mcap"},
    "docs/commands.md: lidar-mcap ingest semantickitti ../shared/data/semantickitti-real --sequence 00 --frames 0..6 \\": [],
    "docs/commands.md: lidar-mcap info 00.mcap             # table": ["00.mcap"],
    "docs/commands.md: lidar-mcap map 00.mcap 00-map.mcap --radius 50": {"00.mcap": "00.mcap", "drive.mcap": "drive-2.mcap"},
    "docs/commands.md: lidar-mcap plot-log refiner.loss.csv -o refiner.loss.png": ["refiner.loss.csv"],
    "docs/commands.md: lidar-mcap simulate rsim --frames 40 --seed 21 --randomize": [],
    "docs/agreement.md: lidar-mcap complete 00-map.mcap 00-a2r.mcap --agreement 2 --refiner models/lite-refiner-agreement.safetensors":
        {"00-map.mcap": "00-map-2.mcap"},
}

TRAINS = "trains a model (an hour or more on 2 cores)"
BENCH = "a benchmark: minutes of timed runs"
SKIP = {
    'docs/model.md: for v in "full:" "nopoint:--no-point-wise" "noscene:--no-scene-wise" "none:--no-structural"; do': TRAINS,
    "README.md: # 1. The demo: the built-in simulator makes a 40-scan drive (seed 1001, never trained on)":
        "the demo and the test suite themselves (CI runs tests/run.sh)",
    "README.md: SEED=0 bash benches/real_frames.sh": BENCH,
    "README.md: lidar-mcap train sim-1-map.mcap sim-2-map.mcap -o teacher.safetensors --preset lite --steps 8000": TRAINS,
    "README.md: lidar-mcap distill sim-1-map.mcap sim-2-map.mcap --teacher models/lite-teacher.safetensors \\": TRAINS,
    "README.md: lidar-mcap complete sim-1-map.mcap sim-1-c8.mcap --steps 8 --seed 1 --no-refine": TRAINS,
    "README.md: lidar-mcap train-occupancy sim-1-map.mcap sim-2-map.mcap -o occupancy.safetensors --steps 16000":
        "trains a model (minutes; needs mapped drives)",
    "docs/guidance-free.md: # the training drives, as for the occupancy stage (occupancy.md#reproduction): d{1..8}, d{21..24}":
        TRAINS,
    "docs/commands.md: lidar-mcap train-occupancy d{1..8}-map.mcap d{21..24}-map.mcap -o lite-occupancy.safetensors --steps 16000 --seed 0":
        "trains a model (minutes; needs mapped drives)",
    "docs/occupancy.md: for s in 1 2 3 4 5 6 7 8; do": "simulates 12 drives and trains the shipped occupancy network",
    "docs/occupancy.md: lidar-mcap complete v101-loo.mcap n-v101.mcap --limit 5 --no-occupancy":
        "needs the validation drives (surface-projection.md#reproduction); tests/python/test_occupancy_oracle.py runs the bench",
    "docs/occupancy.md: # the validation drives of the sixth round (surface-projection.md#reproduction), and both.sh":
        "a table run: the validation drives, the held-out drive and the real frames",
    "README.md: lidar-mcap view 00-completed.mcap": "opens a viewer window",
    "README.md: lidar-mcap bench ingest ../shared/data/semantickitti-real        # beside zstd -1 -T<cores> on the same .bin bytes": BENCH,
    "README.md: python -m lidar_mcap.ray complete 00-map.mcap 00-completed.mcap --shards 8 --steps 8 --seed 0":
        "starts a Ray cluster (tests/python/test_ray.py runs the driver)",
    "docs/benchmarks.md: BENCHES=model bash benches/compare_binaries.sh OLD_967ba54 target/release/lidar-mcap 2":
        BENCH + ", and needs a second build",
    "docs/benchmarks.md: lidar-mcap bench --runs 5 ingest ../shared/data/semantickitti-real": BENCH,
    "docs/commands.md: lidar-mcap simulate sim --layout semantickitti --sequence 00 --frames 50 --seed 7":
        "simulates 100 scans (the README's 5-scan simulate block runs)",
    "docs/commands.md: lidar-mcap train sim-1-map.mcap sim-2-map.mcap -o teacher.safetensors --preset lite --steps 8000": TRAINS,
    "docs/commands.md: lidar-mcap train sim-{1..6}-map.mcap rsim-{21..32}-map.mcap --init models/lite-teacher.safetensors \\": TRAINS,
    "docs/commands.md: lidar-mcap distill sim-1-map.mcap sim-2-map.mcap --teacher models/lite-teacher.safetensors \\": TRAINS,
    "docs/commands.md: # ScoreLiDAR against the guided teacher score ε_u + W·(ε_c − ε_u):": TRAINS,
    "docs/commands.md: lidar-mcap complete 00-map.mcap 00-completed.mcap              # embedded student (2 samples × 4 steps) + embedded refiner":
        "eleven completions of every scan, a teacher at 50 steps among them (the README's complete block runs)",
    "docs/commands.md: lidar-mcap merge 00-map.mcap shard-0.mcap shard-1.mcap shard-2.mcap -o 00-completed.mcap":
        "needs three shards (the README's merge block makes two and merges them)",
    "docs/commands.md: lidar-mcap complete sim-1-map.mcap sim-1-c8.mcap --steps 8 --seed 1 --no-refine": TRAINS,
    "docs/commands.md: lidar-mcap eval 00-completed.mcap --json --plot cd.png --csv frames.csv --write 00-eval.mcap":
        "needs completions at three step counts and .bin clouds of a prediction (the README's eval block runs)",
    "docs/commands.md: lidar-mcap bench ingest ../shared/data/semantickitti-real        # beside zstd -1 -T<cores> on the same .bin bytes": BENCH,
    "docs/drive-map.md: lidar-mcap simulate sim40 --frames 40 --seed 11 && lidar-mcap ingest semantickitti sim40 --sequence 00 -o sim40.mcap":
        "simulates and completes a 40-scan drive: several minutes",
    "docs/model.md: for s in $(seq 1 12); do": TRAINS,
    "docs/model.md: lidar-mcap distill --teacher models/lite-teacher.safetensors $(ls sim-{1..12}-map.mcap) \\": TRAINS,
    "docs/model.md: N=5 FREE=models/lite-student-guidance-free.safetensors bash benches/distill_tables.sh \\":
        BENCH + " (needs the held-out drives and the ablation students)",
    "docs/model.md: lidar-mcap distill --teacher models/lite-student.safetensors --student-init models/lite-student.safetensors \\": TRAINS,
    "docs/model.md: lidar-mcap complete real-map.mcap gf.mcap --model models/lite-student-guidance-free.safetensors --limit 1":
        "redraws a picture in docs/ with ../shared/tools/bev_plot.py",
    "docs/model.md: for s in $(seq 1 9); do            # sim-$s-map.mcap as for the teacher above": TRAINS,
    "docs/model.md: N=5 FREE=models/lite-student-guidance-free.safetensors REFINER=models/lite-refiner.safetensors \\":
        BENCH + " (needs the held-out drives)",
    "docs/model.md: lidar-mcap ingest semantickitti ../shared/data/semantickitti-real --sequence 00 --frames 0..6 \\":
        "a table run: six scans completed at 8 steps, then three evals (the README's complete and eval blocks run the same commands)",
    "docs/model.md: lidar-mcap simulate sim-101 --frames 40 --seed 101": "a table run: a 40-scan drive, one row per flag set",
    "docs/model.md: for s in 1 2 3 4 5; do": TRAINS,
    "docs/model.md: for s in 1 2 3 4 5; do   # the second round's refiner: its coarse inputs": TRAINS,
    "docs/model.md: SEED=0 bash benches/real_frames.sh        # SEED=1, SEED=2 for the other seeds": BENCH,
    "docs/model.md: INPUT=sim-1003-map.mcap N=3 bash benches/real_frames.sh": BENCH + " (needs the held-out drive)",
    "docs/randomized-training.md: for s in $(seq 21 32); do": TRAINS,
    "docs/randomized-training.md: bash benches/short_drives.sh sd": BENCH,
    "docs/true-scene.md: PYTHON=.venv/bin/python bash benches/true_scene.sh ts    # both tables and the goals (about 8 minutes)": BENCH,
    'docs/model.md: bash benches/short_drives.sh sd near-0.3="--fill-max-distance 0.3" near-0.5="--fill-max-distance 0.5" \\': BENCH,
    "docs/dense-condition.md: lidar-mcap train sim-{1..6}-map.mcap rsim-{21..32}-map.mcap \\": TRAINS,
    "docs/dense-condition.md: lidar-mcap distill --teacher teacher-c25k.safetensors sim-{1..6}-map.mcap rsim-{21..32}-map.mcap \\": TRAINS,
    "docs/far-fill.md: # the validation drives": BENCH + " (two 40-scan drives simulated, mapped and completed)",
    "docs/surface-projection.md: cat > both.sh <<'EOF'": BENCH + " (seven validation drives, each completed four ways)",
    "docs/coverage-and-samples.md: lidar-mcap distill sim-{1..12}-map.mcap --teacher models/lite-teacher.safetensors \\": TRAINS,
    'docs/coverage-and-samples.md: for n in 2 4 8 16; do bash both.sh "1x$n" --steps 1 --samples $n; done':
        BENCH + " (the seven validation drives of surface-projection.md, completed seven ways)",
    "docs/agreement.md: for s in 1 2 3 4 5; do": TRAINS,
    "docs/agreement.md: bash both.sh a1 --agreement 1":
        BENCH + " (the seven validation drives of surface-projection.md, completed five ways)",
    "docs/model.md: for r in 1 2 3; do": BENCH + " (needs the held-out drive)",
    "docs/model.md: for r in 1 2 3 4 5; do": BENCH + " (needs the held-out drive)",
    "docs/model.md: lidar-mcap complete real-loo.mcap default.mcap --limit 1": "redraws a picture with ../shared/tools/bev_plot.py",
    "docs/model.md: lidar-mcap complete real-loo.mcap projected.mcap --limit 1": "redraws a picture with ../shared/tools/bev_plot.py",
    "docs/model.md: lidar-mcap complete sim-101-map.mcap c.mcap --limit 5 --no-refine --samples 1 --steps 8 --guidance-interval 0..=375":
        "a table run on the validation drive, one row per flag set",
    "docs/model.md: for m in \"--model models/lite-teacher.safetensors --steps 50\" \"--steps 8 --samples 1\" \\":
        BENCH + " (needs the held-out drive)",
    "docs/python.md: bash scripts/build-wheel.sh   # → dist/lidar_mcap-0.1.0-cp39-abi3-linux_x86_64.whl (path on stdout)":
        "builds and installs the wheel (tests/run.sh builds it; test_wheel.py installs it into a fresh venv)",
    "docs/ray.md: pip install dist/lidar_mcap-0.1.0-cp39-abi3-linux_x86_64.whl 'ray>=2.9'   # module and command":
        "needs a Ray cluster (tests/python/test_ray.py runs the driver on a local Ray)",
    "docs/viewers.md: lidar-mcap view 00-completed.mcap": "opens a viewer window",
    "docs/step-time.md: OLD=../old306/target/release/lidar-mcap":
        BENCH + " (needs the 306886d binary built beside this one, and the held-out drive)",
    "docs/step-time.md: O=../main-467af7f/target/release/lidar-mcap   # the previous binary; OLD: the 306886d one":
        BENCH + " (needs the 467af7f and 306886d binaries built beside this one, and the held-out drive)",
    "docs/step-time.md: O=../previous/target/release/lidar-mcap   # the binary before this round's change":
        BENCH + " (needs the previous binary built beside this one, and the held-out drive)",
    "docs/step-time.md: O=../previous/target/release/lidar-mcap   # the binary before the nineteenth round's change":
        BENCH + " (needs the previous binary and the 306886d one built beside this one, and the held-out drive)",
    "docs/step-time.md: O=../previous/target/release/lidar-mcap   # the binary before the twentieth round's change":
        BENCH + " (needs the previous binary built beside this one)",
    "docs/ros2.md: .venv/bin/python tests/python/ros2_fixture.py bag        # → bag/bag.mcap":
        "tests/python/test_ros2.py runs this pipeline on the same fixture and checks its numbers",
}


def bash_blocks():
    """(key, text) of every ```bash block, in file order."""
    out = []
    for path in DOCS:
        rel = path.relative_to(ROOT).as_posix()
        for m in re.finditer(r"^```bash\n(.*?)^```", path.read_text(), re.S | re.M):
            first = next(line for line in m.group(1).splitlines() if line.strip()).strip()
            out.append((f"{rel}: {first}", m.group(1)))
    return out


def test_every_bash_block_is_run_or_skipped_with_a_reason():
    keys = [k for k, _ in bash_blocks()]
    assert len(keys) == len(set(keys)), "two blocks of one file share a first line: make it unique"
    unlisted = [k for k in keys if k not in RUN and k not in SKIP]
    assert not unlisted, "blocks neither run nor skipped (add each to RUN or SKIP in test_docs.py):\n" + "\n".join(unlisted)
    assert not set(RUN) & set(SKIP)
    stale = [k for k in [*RUN, *SKIP] if k not in keys]
    assert not stale, "RUN/SKIP entries that match no block:\n" + "\n".join(stale)


@pytest.fixture(scope="session")
def prerequisites(tmp_path_factory):
    """The files blocks need, made once: the six real frames ingested (00.mcap) and mapped
    (00-map.mcap); the first two of them mapped (00-map-2.mcap) and completed at one step
    (00-completed-2.mcap); a rosbag2 log of those two (drive-2.mcap); a training log."""
    d = tmp_path_factory.mktemp("doc-prerequisites")
    run("ingest", "semantickitti", REAL, "--sequence", "00", "--frames", "0..6", "--allow-missing-labels",
        "-o", d / "00.mcap")
    run("map", d / "00.mcap", d / "00-map.mcap")
    run("ingest", "semantickitti", REAL, "--sequence", "00", "--frames", "0..2", "--allow-missing-labels",
        "-o", d / "00-2.mcap")
    run("map", d / "00-2.mcap", d / "00-map-2.mcap")
    run("complete", d / "00-map-2.mcap", d / "00-completed-2.mcap", "--steps", "1")
    seq, two = REAL / "sequences" / "00", d / "seq-2"
    (two / "velodyne").mkdir(parents=True)
    for name in ["calib.txt", "poses.txt", "times.txt"]:
        shutil.copy(seq / name, two / name)
    (two / "labels").symlink_to(seq / "labels")
    for scan in sorted((seq / "velodyne").glob("*.bin"))[:2]:
        (two / "velodyne" / scan.name).symlink_to(scan)
    subprocess.run([sys.executable, ROOT / "tests/python/ros2_fixture.py", d / "bag", "--sequence", two],
                   check=True, capture_output=True)
    shutil.copy(d / "bag" / "bag.mcap", d / "drive-2.mcap")
    shutil.copy(ROOT / "models" / "lite-refiner.loss.csv", d / "refiner.loss.csv")
    return d


def sandbox(tmp_path):
    """A folder that looks like the repository root beside ../shared, with `lidar-mcap` first
    on PATH and `.venv/bin/python` this Python."""
    work = tmp_path / "work"
    (work / ".venv" / "bin").mkdir(parents=True)
    (tmp_path / "shared").symlink_to(ROOT.parent / "shared")
    for name in ["models", "fixtures", "tests", "benches", "scripts", "viewer"]:
        (work / name).symlink_to(ROOT / name)
    py = work / ".venv" / "bin" / "python"
    py.write_text(f'#!/bin/sh\nexec "{sys.executable}" "$@"\n')
    py.chmod(0o755)
    bindir = tmp_path / "bin"
    bindir.mkdir()
    (bindir / "lidar-mcap").symlink_to(pathlib.Path(binary()).resolve())
    env = dict(os.environ, PATH=f"{bindir}:{os.environ['PATH']}")
    return work, env


@pytest.mark.parametrize("key", sorted(RUN))
def test_bash_block_runs(key, tmp_path, prerequisites):
    text = dict(bash_blocks()).get(key)
    assert text is not None, f"no block {key!r}"
    work, env = sandbox(tmp_path)
    needs = RUN[key]
    for name, made in (needs.items() if isinstance(needs, dict) else zip(needs, needs)):
        shutil.copy(prerequisites / made, work / name)
    res = subprocess.run(["bash", "-euo", "pipefail", "-c", text], cwd=work, env=env,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, f"{key}\n--- stdout\n{res.stdout[-3000:]}\n--- stderr\n{res.stderr[-3000:]}"


# --- links ---------------------------------------------------------------------------------

def anchors(path):
    """GitHub's heading anchors: lowercase, punctuation dropped, spaces to '-', repeats -1, -2."""
    seen, out = {}, set()
    fence = False
    for line in path.read_text().splitlines():
        if line.startswith("```"):
            fence = not fence
        m = None if fence else re.match(r"^#{1,6} (.*)", line)
        if not m:
            continue
        slug = "".join(c for c in m.group(1).strip().lower() if c.isalnum() or c in " -_").replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def links(path):
    """(target) of every Markdown link and image outside code, in order."""
    text = re.sub(r"^```.*?^```", "", path.read_text(), flags=re.S | re.M)
    text = re.sub(r"`[^`\n]*`", "", text)
    return re.findall(r"\]\(([^)\s]+)\)", text)


def test_every_relative_link_and_anchor_resolves():
    bad = []
    for path in DOCS:
        for target in links(path):
            if re.match(r"[a-z]+:", target):
                continue
            file, _, anchor = target.partition("#")
            dest = (path.parent / file).resolve() if file else path
            where = f"{path.relative_to(ROOT)}: ({target})"
            if not dest.exists():
                bad.append(f"{where}: no file {dest}")
            elif anchor and (dest.suffix != ".md" or anchor not in anchors(dest)):
                bad.append(f"{where}: no heading #{anchor} in {dest.relative_to(ROOT)}")
    assert not bad, "\n".join(bad)


def test_readme_is_a_front_page():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 400


def test_architecture_names_paths_that_exist():
    text = (ROOT / "ARCHITECTURE.md").read_text()
    missing = []
    for name in sorted(set(re.findall(r"`([A-Za-z0-9_./-]+(?:\.rs|\.py|\.sh|\.md|/))`", text))):
        hits = [p for p in [ROOT / name, *ROOT.glob(f"src/**/{name}"), *ROOT.glob(f"python/**/{name}")]
                if p.exists()]
        if not hits:
            missing.append(name)
    assert not missing, f"ARCHITECTURE.md names paths that do not exist: {missing}"


# --- no measurement lost ----------------------------------------------------------------------

def test_no_table_row_of_the_old_readme_is_lost():
    sys.path.insert(0, str(ROOT / "scripts"))
    import check_docs_tables

    try:
        found, missing = check_docs_tables.check()
    except subprocess.CalledProcessError:
        pytest.skip(f"commit {check_docs_tables.REFERENCE} is not in this clone's history")
    assert found > 0 and not missing, "rows lost:\n" + "\n".join(missing)
