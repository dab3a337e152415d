#!/usr/bin/env bash
# ScoreLiDAR's step table (each row coarse and + refinement) and the structural-loss ablation
# table on held-out mapped sequences (outputs of `lidar-mcap map` on drives never trained on),
# one run, one machine, one model after another so the timings are comparable.
#
#   [REFINER=R.safetensors] [FREE=F.safetensors] benches/distill_tables.sh TEACHER STUDENT HELD.mcap... [-- NAME=STUDENT...]
#
# Every configuration completes the first N scans (default 5) of every held-out file with
# `complete --record-timing --refiner R` (R default: models/lite-refiner.safetensors; REFINER=none
# for coarse rows only), then `eval --json` scores /completion/points (the refined scene) and
# /completion/coarse (the diffusion output of the same run) against the map's ground truth. The
# raw scan (do-nothing baseline) is scored on the same scans. The teacher runs with guidance
# w = TCFG (default 4), the students with w = SCFG (default 2) and also w = 1; the ablation
# students after `--` (NAME=PATH) at 8 and 1 steps; FREE, a guidance-free student (`distill
# --teacher-cfg` or `--guided-regression`), at 8, 4, 2 and 1 steps with w = 1. s/scan: the median of the per-file medians;
# a coarse row's time excludes the refiner's. IoU: the mean of the per-scan values.
set -euo pipefail
here=$(dirname "$0")
B=${LIDAR_MCAP_BIN:-$here/../target/release/lidar-mcap}
N=${N:-5}
REFINER=${REFINER:-$here/../models/lite-refiner.safetensors}
TEACHER=$1
STUDENT=$2
shift 2
HELD=()
while [[ $# -gt 0 && $1 != -- ]]; do
  HELD+=("$1")
  shift
done
ABLATIONS=()
if [[ $# -gt 0 ]]; then
  shift
  ABLATIONS=("$@")
fi
work=${WORK:-$(mktemp -d)}
mkdir -p "$work"
echo "work folder: $work" >&2
# One diffusion sample per scan, guided at every step unless GUIDANCE names an interval (the
# tables' sampling; the embedded student's defaults pool 2 samples guided at t <= 375), and the
# refined scene not carved.
GUIDANCE=${GUIDANCE:-all}
refine=(--refiner "$REFINER" --keep-free-space)
[[ $REFINER == none ]] && refine=(--no-refine)
refine+=(--samples 1 --guidance-interval "$GUIDANCE")

# run NAME MODEL STEPS CFG: complete + eval every held-out file
run() {
  local name=$1 model=$2 steps=$3 cfg=$4 i=0
  for held in "${HELD[@]}"; do
    i=$((i + 1))
    local out="$work/$name.$i.mcap"
    "$B" complete "$held" "$out" --model "$model" --steps "$steps" --cfg "$cfg" \
      --limit "$N" --record-timing --seed 0 "${refine[@]}" 2> "$work/$name.$i.log"
    "$B" info "$out" --json > "$work/$name.$i.info.json"
    "$B" eval "$out" --json --max-scans "$N" > "$work/$name.$i.eval.json" 2>> "$work/$name.$i.log"
    if [[ $REFINER != none ]]; then
      "$B" eval "$out" --prediction /completion/coarse --json --max-scans "$N" \
        > "$work/$name.$i.coarse.eval.json" 2>> "$work/$name.$i.log"
    fi
    if [[ ! -f "$work/raw.$i.eval.json" ]]; then
      "$B" eval "$out" --prediction /velodyne/points --json --max-scans "$N" \
        > "$work/raw.$i.eval.json" 2>> "$work/$name.$i.log"
    fi
    rm -f "$out"
  done
  echo "$name" >> "$work/runs.txt"
  echo "done: $name" >&2
}

rm -f "$work/runs.txt"
TCFG=${TCFG:-4}
SCFG=${SCFG:-2}
run "teacher@50 w=$TCFG" "$TEACHER" 50 "$TCFG"
run "teacher@8 w=$TCFG" "$TEACHER" 8 "$TCFG"
for s in 8 4 2 1; do run "student@$s w=$SCFG" "$STUDENT" "$s" "$SCFG"; done
for s in 8 1; do run "student@$s w=1" "$STUDENT" "$s" 1; done
if [[ -n ${FREE:-} ]]; then
  for s in 8 4 2 1; do run "guidance-free student@$s w=1" "$FREE" "$s" 1; done
fi
for pair in "${ABLATIONS[@]}"; do
  name=${pair%%=*}
  for s in 8 1; do run "$name@$s w=$SCFG" "${pair#*=}" "$s" "$SCFG"; done
done

python3 - "$work" "${#HELD[@]}" "$REFINER" <<'PY'
import json, os, statistics, sys
work, files, refiner = sys.argv[1], int(sys.argv[2]), sys.argv[3]
runs = [l.strip() for l in open(f"{work}/runs.txt") if l.strip()]

def frames(prefix):
    out = []
    for i in range(1, files + 1):
        out += json.load(open(f"{work}/{prefix}.{i}.eval.json"))["frames"]
    return out

def seconds(name, coarse):
    # per-file medians of the per-scan wall time, weighted equally (same N per file)
    meds = []
    for i in range(1, files + 1):
        meta = json.load(open(f"{work}/{name}.{i}.info.json"))["metadata"]["lidar-mcap.completion"]
        total = float(meta["seconds_per_scan_median"])
        refine = float(meta.get("refine_seconds_per_scan_median", 0))
        meds.append(total - refine if coarse else total)
    return statistics.median(meds)

def row(rows, secs):
    mean = lambda key: sum(r[key] for r in rows) / len(rows)
    return dict(cd=mean("cd"), jsd=mean("jsd_bev"), emd=mean("emd"), fscore=mean("fscore"),
                precision=mean("precision"), iou=[mean(f"iou_{v}") for v in ("0.5", "0.2", "0.1")],
                points=mean("pred_points"), seconds=secs, frames=len(rows))

table = {"raw scan": row(frames("raw"), None)}
refined = refiner != "none"
for name in runs:
    if refined:
        coarse = []
        for i in range(1, files + 1):
            coarse += json.load(open(f"{work}/{name}.{i}.coarse.eval.json"))["frames"]
        table[name] = row(coarse, seconds(name, True))
        table[f"{name} + refiner"] = row(frames(name), seconds(name, False))
    else:
        table[name] = row(frames(name), seconds(name, True))
json.dump(table, open(f"{work}/tables.json", "w"), indent=1)
base = table[runs[0]]["seconds"]
print("| model @ steps | CD (m) ↓ | JSD BEV ↓ | EMD (m) ↓ | F-score ↑ | precision ↑ | IoU 0.5 / 0.2 / 0.1 ↑ | points/scan | s/scan | speed-up vs teacher@50 | scans |")
print("| --- | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: |")
for name, r in table.items():
    s = "–" if r["seconds"] is None else f"{r['seconds']:.2f}"
    x = "–" if r["seconds"] is None else f"{base / r['seconds']:.1f}×"
    iou = " / ".join(f"{v:.3f}" for v in r["iou"])
    print(f"| {name} | {r['cd']:.4f} | {r['jsd']:.4f} | {r['emd']:.3f} | {r['fscore']:.4f} | {r['precision']:.4f} | {iou} | {r['points']:,.0f} | {s} | {x} | {r['frames']} |")
PY
