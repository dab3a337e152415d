#!/usr/bin/env bash
# Validation with the real frames' protocol, on simulated drives only: short drives of 6 scans,
# each scan scored against the map of the other five (`map --leave-one-out`), every scan
# completed. A 40-scan drive's leave-one-out map sees a third of the ground truth that one scan
# does not (unseen share 0.32-0.39); six neighbouring scans leave about a tenth unseen (0.11
# here, 0.096 on the real frames), so this is the validation that asks what the real frames ask.
#
#   [SEED=0] benches/short_drives.sh [WORK] [NAME=FLAGS ...]
#
# Drives: seeds 101, 102, 103 (plain simulator) and 201, 202 (`simulate --randomize`), none used
# in training. Rows: the raw scan, `--no-diffusion`, the default and `--steps 8 --samples 1`,
# then each NAME=FLAGS given (flags for `complete`). Every value is the mean over the 5 drives of
# `eval`'s summary (30 scans); `cd plain` / `cd randomised` split the CD by drive kind.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
B=${LIDAR_MCAP_BIN:-$here/../target/release/lidar-mcap}
SEED=${SEED:-0}
work=${1:-$(mktemp -d)}
shift || true
mkdir -p "$work"
echo "work folder: $work" >&2
drives=(p101 p102 p103 r201 r202)
for d in "${drives[@]}"; do
  [[ -f $work/$d-loo.mcap ]] && continue
  flags=()
  [[ $d == r* ]] && flags=(--randomize)
  "$B" simulate "$work/$d" --frames 6 --seed "${d:1}" "${flags[@]}" 2> /dev/null
  "$B" ingest semantickitti "$work/$d" -o "$work/$d.mcap" 2> /dev/null
  "$B" map "$work/$d.mcap" "$work/$d-loo.mcap" --leave-one-out 2> /dev/null
  rm -rf "${work:?}/$d" "$work/$d.mcap"
done

rows=()
# row NAME COMPLETE-FLAGS...: every drive completed and scored (NAME raw: the scan itself)
row() {
  local name=$1
  shift
  for d in "${drives[@]}"; do
    if [[ $name == raw ]]; then
      "$B" eval "$work/$d-loo.mcap" --prediction /velodyne/points --json > "$work/$name.$d.json"
    else
      "$B" complete "$work/$d-loo.mcap" "$work/$name.$d.mcap" --seed "$SEED" "$@" 2> /dev/null
      "$B" eval "$work/$name.$d.mcap" --json > "$work/$name.$d.json"
      rm -f "$work/$name.$d.mcap"
    fi
  done
  rows+=("$name")
  echo "done: $name" >&2
}
row raw
row no-diffusion --no-diffusion
row default
row one-sample-8-steps --steps 8 --samples 1
for spec in "$@"; do
  # shellcheck disable=SC2086
  row "${spec%%=*}" ${spec#*=}
done

python3 - "$work" "${drives[*]}" "${rows[@]}" << 'EOF'
import json, math, sys
work, drives, rows = sys.argv[1], sys.argv[2].split(), sys.argv[3:]
keys = ["cd", "jsd_bev", "precision", "recall", "fscore", "iou_0.2", "unseen_share",
        "unseen_recall_0.2", "unseen_precision_0.2"]
def mean(values):
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else math.nan
print("| row | " + " | ".join(keys) + " | cd plain | cd randomised |")
print("| --- |" + " ---: |" * (len(keys) + 2))
for name in rows:
    s = {d: json.load(open(f"{work}/{name}.{d}.json"))["summary"] for d in drives}
    cells = [mean(s[d].get(k) for d in drives) for k in keys]
    cells += [mean(s[d]["cd"] for d in drives if d[0] == kind) for kind in "pr"]
    print(f"| {name} | " + " | ".join("–" if math.isnan(c) else f"{c:.4f}" for c in cells) + " |")
EOF
