#!/usr/bin/env bash
# The ground truth that a perfect completion would be, scored by the real frames' protocol.
#
# Each simulated drive is made twice from one seed: its first 6 scans with the leave-one-out
# map of the other five (the real frames' protocol: `benches/real_frames.sh`,
# `benches/short_drives.sh`), and all 40 scans with `map` (the held-out drive's protocol). The
# 40-scan ground truth of scan k, the scene as 40 scans saw it, is then a prediction like any
# other: the "true scene" row. Every row is scored by `eval` against both ground truths, so
# each goal of issue 26 can be asked of the truth itself.
#
#   [SEED=0] benches/true_scene.sh [WORK]
#
# Drives: seeds 101, 102, 103 (plain simulator) and 201, 202 (`--randomize`); none is used in
# training. Rows: the raw scan, `--no-diffusion`, the default and the true scene; values are the
# means over the 5 drives of `eval`'s summary (30 scans).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
B=${LIDAR_MCAP_BIN:-$here/../target/release/lidar-mcap}
PY=${PYTHON:-python3}
SEED=${SEED:-0}
work=${1:-$(mktemp -d)}
mkdir -p "$work"
echo "work folder: $work" >&2
drives=(101 102 103 201 202)
predictions=/velodyne/points,/no_diffusion/points,/completion/points,/true_scene/points
for seed in "${drives[@]}"; do
  d=$work/$seed
  if [[ ! -f $d-scored.mcap ]]; then
    flags=()
    [[ $seed == 2* ]] && flags=(--randomize)
    "$B" simulate "$d" --frames 40 --seed "$seed" "${flags[@]}" 2> /dev/null
    "$B" ingest semantickitti "$d" -o "$d-40.mcap" 2> /dev/null
    "$B" ingest semantickitti "$d" --frames 0..6 -o "$d-6.mcap" 2> /dev/null
    "$B" map "$d-40.mcap" "$d-40-map.mcap" 2> /dev/null
    "$B" map "$d-6.mcap" "$d-6-loo.mcap" --leave-one-out 2> /dev/null
    "$B" complete "$d-6-loo.mcap" "$d-default.mcap" --seed "$SEED" 2> /dev/null
    "$B" complete "$d-6-loo.mcap" "$d-nodiff.mcap" --seed "$SEED" --no-diffusion 2> /dev/null
    "$PY" "$here/true_scene.py" "$d-6-loo.mcap" "$d-40-map.mcap" "$d-scored.mcap" \
      /completion/points="$d-default.mcap" /no_diffusion/points="$d-nodiff.mcap"
    rm -rf "${d:?}" "$d-40.mcap" "$d-6.mcap" "$d-40-map.mcap" "$d-6-loo.mcap" "$d-default.mcap" "$d-nodiff.mcap"
  fi
  for gt in /ground_truth/points /ground_truth/dense; do
    "$B" eval "$d-scored.mcap" --prediction "$predictions" --ground-truth "$gt" --json \
      > "$d.${gt##*/}.json"
  done
  echo "done: drive $seed" >&2
done

"$PY" - "$work" "${drives[*]}" << 'PY'
import json, sys
work, drives = sys.argv[1], sys.argv[2].split()
names = {"/velodyne/points": "raw scan", "/no_diffusion/points": "`--no-diffusion`",
         "/completion/points": "default", "/true_scene/points": "true scene (40-scan `map` ground truth)"}
keys = ["cd", "emd", "fscore", "precision", "recall", "iou_0.1", "iou_0.2", "iou_0.5", "jsd_3d", "jsd_bev",
        "unseen_share", "unseen_recall_0.2", "unseen_recall_0.5", "unseen_precision_0.2"]
for gt, title in [("points", "the 5 neighbours' leave-one-out map (the real frames' protocol)"),
                  ("dense", "the 40-scan `map` (the held-out drive's protocol)")]:
    print(f"\nscored against {title}; mean of {len(drives)} drives, 6 scans each\n")
    print("| prediction | " + " | ".join(keys) + " |")
    print("| --- |" + " ---: |" * len(keys))
    runs = [json.load(open(f"{work}/{d}.{gt}.json")) for d in drives]
    for topic, name in names.items():
        values = []
        for k in keys:
            xs = [r["summaries"][topic].get(k) for r in runs]
            xs = [x for x in xs if x is not None]
            values.append(f"{sum(xs) / len(xs):.4f}" if xs else "–")
        print(f"| {name} | " + " | ".join(values) + " |")
PY
