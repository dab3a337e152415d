#!/usr/bin/env bash
# The ground truth that a perfect completion would be, scored by the real frames' protocol.
#
# Each simulated drive (40 scans) is ingested twice: its first 6 scans, with the leave-one-out
# map of the other five (the real frames' protocol, as in `benches/real_frames.sh`), and all
# 40, with `map` (the held-out drive's protocol). The 40-scan ground truth of scan k, the scene
# as 40 scans saw it, is then a prediction like any other: the "true scene" row. Every row is
# scored by `eval` against both ground truths, so each goal of issue 26 can be asked of the
# truth itself.
#
#   [SEED=0] [PYTHON=.venv/bin/python] benches/true_scene.sh [WORK]
#
# Drives: seeds 101, 102, 103 (plain simulator) and 201, 202 (`--randomize`); none is used in
# training. Rows: the raw scan, `--no-diffusion`, the default and the true scene; values are the
# means over the drives of `eval`'s summary. WORK keeps each drive's scored file
# (D-sSEED-scored.mcap, which opens in Foxglove and rerun) and each step's log (D.log).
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
  scored=$d-s$SEED-scored.mcap
  if [[ ! -f $scored ]]; then
    randomize=()
    [[ $seed == 2* ]] && randomize=(--randomize)
    {
      "$B" simulate "$d" --frames 40 --seed "$seed" ${randomize[@]+"${randomize[@]}"}
      "$B" ingest semantickitti "$d" -o "$d-40.mcap"
      "$B" ingest semantickitti "$d" --frames 0..6 -o "$d-6.mcap"
      "$B" map "$d-40.mcap" "$d-40-map.mcap"
      "$B" map "$d-6.mcap" "$d-6-loo.mcap" --leave-one-out
      "$B" complete "$d-6-loo.mcap" "$d-default.mcap" --seed "$SEED"
      "$B" complete "$d-6-loo.mcap" "$d-nodiff.mcap" --seed "$SEED" --no-diffusion
      "$PY" "$here/true_scene.py" "$d-6-loo.mcap" "$d-40-map.mcap" "$scored" \
        /completion/points="$d-default.mcap" /no_diffusion/points="$d-nodiff.mcap"
    } 2> "$d.log" || { echo "drive $seed failed: see $d.log" >&2; exit 1; }
    rm -rf "${d:?}" "$d-40.mcap" "$d-6.mcap" "$d-40-map.mcap" "$d-6-loo.mcap" "$d-default.mcap" "$d-nodiff.mcap"
  fi
  for gt in /ground_truth/points /ground_truth/dense; do
    "$B" eval "$scored" --prediction "$predictions" --ground-truth "$gt" --json > "$d-s$SEED.${gt##*/}.json"
  done
  echo "done: drive $seed" >&2
done

"$PY" - "$work" "$SEED" "${drives[*]}" << 'PY'
import json, sys
work, seed, drives = sys.argv[1], sys.argv[2], sys.argv[3].split()
names = {"/velodyne/points": "raw scan", "/no_diffusion/points": "`--no-diffusion`",
         "/completion/points": "default", "/true_scene/points": "true scene (40-scan `map` ground truth)"}
keys = ["cd", "emd", "fscore", "precision", "recall", "iou_0.1", "iou_0.2", "iou_0.5", "jsd_3d", "jsd_bev",
        "unseen_share", "unseen_recall_0.2", "unseen_recall_0.5", "unseen_precision_0.2"]
means = {}
for gt, title in [("points", "the 5 neighbours' leave-one-out map (the real frames' protocol)"),
                  ("dense", "the 40-scan `map` (the held-out drive's protocol)")]:
    runs = [json.load(open(f"{work}/{d}-s{seed}.{gt}.json")) for d in drives]
    for d, r in zip(drives, runs):
        if r["skipped"]:
            sys.exit(f"drive {d}: eval skipped {r['skipped']}")
    scans = {r["summaries"]["/true_scene/points"]["frames"] for r in runs}
    print(f"\nscored against {title}; mean of {len(drives)} drives, {'/'.join(map(str, scans))} scans each\n")
    print("| prediction | " + " | ".join(keys) + " |")
    print("| --- |" + " ---: |" * len(keys))
    for topic, name in names.items():
        values = []
        for k in keys:
            xs = [x for x in (r["summaries"][topic].get(k) for r in runs) if x is not None]
            means[gt, topic, k] = sum(xs) / len(xs) if xs else None
            values.append(f"{means[gt, topic, k]:.4f}" if xs else "–")
        print(f"| {name} | " + " | ".join(values) + " |")

# Issue 26's real-frame goals, asked of each row on the real frames' protocol.
m = lambda topic, k: means["points", topic, k]
raw, nodiff = "/velodyne/points", "/no_diffusion/points"
goals = [("CD ≤ 0.10 m", lambda t: m(t, "cd") <= 0.10, lambda t: f"{m(t, 'cd'):.4f}"),
         (f"CD ≤ 0.85 × `--no-diffusion`'s ({0.85 * m(nodiff, 'cd'):.4f})",
          lambda t: m(t, "cd") <= 0.85 * m(nodiff, "cd"), lambda t: f"{m(t, 'cd') / m(nodiff, 'cd'):.2f} ×"),
         (f"F-score ≥ the raw scan's ({m(raw, 'fscore'):.4f})", lambda t: m(t, "fscore") >= m(raw, "fscore"),
          lambda t: f"{m(t, 'fscore'):.4f}"),
         (f"precision ≥ 0.8 × the raw scan's ({0.8 * m(raw, 'precision'):.4f})",
          lambda t: m(t, "precision") >= 0.8 * m(raw, "precision"), lambda t: f"{m(t, 'precision'):.4f}"),
         ("unseen recall @0.2 ≥ 0.6", lambda t: m(t, "unseen_recall_0.2") >= 0.6,
          lambda t: f"{m(t, 'unseen_recall_0.2'):.4f}")]
rows = ["/true_scene/points", "/completion/points", nodiff]
print("\nissue 26's real-frame goals on the real frames' protocol (✓ met, ✗ missed)\n")
print("| goal | true scene | default | `--no-diffusion` |")
print("| --- | ---: | ---: | ---: |")
for goal, met, shown in goals:
    print(f"| {goal} | " + " | ".join(f"{shown(t)} {'✓' if met(t) else '✗'}" for t in rows) + " |")
PY
