#!/usr/bin/env bash
# Issue 26's table: the real KITTI frames 0-5 scored against leave-one-out ground truth (each
# scan against the map of the other five), every metric `eval` prints (with --known-space: the
# known_* columns score only what the other scans observed), and seconds per scan.
#
#   [SEED=0] [OLD_REFINER=R] [INPUT=MAPPED.mcap N=K] benches/real_frames.sh [WORK]
#
# Rows, one `complete --record-timing --seed $SEED` each on the same scans:
#   raw scan                              /velodyne/points (the do-nothing baseline)
#   306886d default                       the student@8 guided at every step, its coarse scene
#                                         alone refined by OLD_REFINER (default
#                                         models/lite-refiner.safetensors), without the scan's
#                                         points in the output, not carved, not projected
#   --no-diffusion, OLD_REFINER           the refiner on the scan's own points (the issue's
#                                         "refiner alone": its 150,000 points only, not carved
#                                         or projected)
#   default                               this binary's default (the embedded student at its
#                                         sidecar's 4 steps and 2 samples, the refiner and the
#                                         occupancy stage)
#   default's coarse                      /completion/coarse of the same run (the diffusion output)
#   --no-diffusion, new refiner           the embedded refiner on the scan's own points, plus the
#                                         scan's points (the default output's make-up)
#   teacher@50 + refiner                  models/lite-teacher.safetensors, 50 steps, w = 4
#   default without carving               the default with --keep-free-space
#   one sample at 8 steps                 the default with --steps 8 --samples 1
#   default without surface projection    the default with --no-surface-projection (the default
#                                         before issue 26's sixth round)
#   --no-diffusion without projection     --no-diffusion --no-surface-projection
#   default without the occupancy stage   the default with --no-occupancy (the default before
#                                         issue 26's fourteenth round)
# INPUT (an output of `map`) with N scans replaces the real frames, e.g. a held-out simulated
# drive: `INPUT=held-map.mcap N=3 benches/real_frames.sh`.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
B=${LIDAR_MCAP_BIN:-$here/../target/release/lidar-mcap}
REAL=${REAL:-$here/../../shared/data/semantickitti-real}
OLD_REFINER=${OLD_REFINER:-$here/../models/lite-refiner.safetensors}
TEACHER=${TEACHER:-$here/../models/lite-teacher.safetensors}
SEED=${SEED:-0}
work=${1:-$(mktemp -d)}
mkdir -p "$work"
echo "work folder: $work" >&2
if [[ -n ${INPUT:-} ]]; then
  loo=$INPUT
  N=${N:-3}
else
  "$B" ingest semantickitti "$REAL" --sequence 00 --frames 0..6 --allow-missing-labels \
    -o "$work/real.mcap" 2> /dev/null
  "$B" map "$work/real.mcap" "$work/loo.mcap" --leave-one-out 2> /dev/null
  loo=$work/loo.mcap
  N=6
fi

# row NAME TOPICS COMPLETE-FLAGS...: complete, then eval the topics of its output
rows=()
row() {
  local name=$1 topics=$2
  shift 2
  local out="$work/$name.mcap"
  "$B" complete "$loo" "$out" --limit "$N" --record-timing --seed "$SEED" "$@" 2> "$work/$name.log"
  "$B" eval "$out" --prediction "$topics" --json --max-scans "$N" --known-space > "$work/$name.eval.json"
  "$B" info "$out" --json > "$work/$name.info.json"
  rm -f "$out"
  rows+=("$name")
  echo "done: $name" >&2
}
row old-default /velodyne/points,/completion/points --refiner-input diffusion \
  --refiner "$OLD_REFINER" --no-scan-points --keep-free-space --guidance-interval all \
  --steps 8 --samples 1 --no-surface-projection --no-occupancy
row old-no-diffusion /completion/points --no-diffusion --refiner "$OLD_REFINER" --no-scan-points \
  --keep-free-space --no-surface-projection
row default /completion/points,/completion/coarse
row no-diffusion /completion/points --no-diffusion
row teacher50 /completion/points --model "$TEACHER" --steps 50
row default-uncarved /completion/points --keep-free-space
row one-sample /completion/points --steps 8 --samples 1
row default-unprojected /completion/points --no-surface-projection
row default-no-occupancy /completion/points --no-occupancy
row no-diffusion-unprojected /completion/points --no-diffusion --no-surface-projection

python3 - "$work" "$N" "$SEED" <<'PY'
import json, sys
work, n, seed = sys.argv[1], int(sys.argv[2]), sys.argv[3]
def load(name):
    ev = json.load(open(f"{work}/{name}.eval.json"))
    info = json.load(open(f"{work}/{name}.info.json"))
    rec = info["metadata"]["lidar-mcap.completion"]
    secs = float(rec["seconds_per_scan_median"])
    refine = float(rec.get("refine_seconds_per_scan_median", "nan"))
    # The occupancy stage runs after the refiner and is timed apart from it.
    occupancy = float(rec.get("occupancy_seconds_per_scan_median", 0))
    return ev, secs, refine, occupancy
rows = []
ev, secs, _, _ = load("old-default")
rows.append(("raw scan", ev["summaries"]["/velodyne/points"], ev["frames_by_prediction"]["/velodyne/points"], None))
rows.append(("306886d default: student@8, coarse alone refined (old refiner)", ev["summaries"]["/completion/points"], ev["frames_by_prediction"]["/completion/points"], secs))
ev, secs, _, _ = load("old-no-diffusion")
rows.append(("--no-diffusion, old refiner", ev["summary"], ev["frames"], secs))
ev, secs, refine, occupancy = load("default")
rows.append(("**default: student@4, 2 samples, guided at t ≤ 375, scan + unseen diffusion, refined, carved, projected**", ev["summaries"]["/completion/points"], ev["frames_by_prediction"]["/completion/points"], secs))
rows.append(("default's coarse (diffusion output)", ev["summaries"]["/completion/coarse"], ev["frames_by_prediction"]["/completion/coarse"], secs - refine - occupancy))
ev, secs, _, _ = load("no-diffusion")
rows.append(("--no-diffusion, new refiner, carved, projected", ev["summary"], ev["frames"], secs))
ev, secs, _, _ = load("teacher50")
rows.append(("teacher@50 w=4, scan + unseen diffusion, refined, carved, projected", ev["summary"], ev["frames"], secs))
ev, secs, _, _ = load("default-uncarved")
rows.append(("default without free-space carving (--keep-free-space)", ev["summary"], ev["frames"], secs))
ev, secs, _, _ = load("one-sample")
rows.append(("default with one sample at 8 steps (--steps 8 --samples 1)", ev["summary"], ev["frames"], secs))
ev, secs, _, _ = load("default-unprojected")
rows.append(("default without surface projection (--no-surface-projection)", ev["summary"], ev["frames"], secs))
ev, secs, _, _ = load("no-diffusion-unprojected")
rows.append(("--no-diffusion without surface projection", ev["summary"], ev["frames"], secs))
ev, secs, _, _ = load("default-no-occupancy")
rows.append(("default without the occupancy stage (--no-occupancy; the default before issue 26's fourteenth round)", ev["summary"], ev["frames"], secs))
keys = ["cd", "jsd_bev", "jsd_3d", "emd", "iou_0.5", "iou_0.2", "iou_0.1", "precision", "recall", "fscore",
        "unseen_share", "unseen_recall_0.2", "unseen_recall_0.5", "unseen_precision_0.2",
        "known_share", "known_cd", "known_precision", "known_fscore"]
print(f"seed {seed}, {rows[0][1]['frames']} scans")
print("| row | " + " | ".join(keys) + " | points/scan | s/scan |")
print("| --- |" + " ---: |" * (len(keys) + 2))
for name, s, frames, secs in rows:
    cells = ["–" if s.get(k) is None else f"{s[k]:.4f}" for k in keys]
    pts = sum(f["pred_points"] for f in frames) / len(frames)
    print(f"| {name} | " + " | ".join(cells) + f" | {pts:,.0f} | " + ("–" if secs is None else f"{secs:.2f}") + " |")
PY
