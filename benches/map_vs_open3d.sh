#!/usr/bin/env bash
# Map build, same run: `lidar-mcap map` vs the LiDiff-style Open3D reference (refbench/map_ref.py,
# accumulate + voxel_down_sample(0.1) after every scan), on the same simulated scans, with peak RSS.
# usage: benches/map_vs_open3d.sh [FRAMES...]   (default: 50 500; the reference runs up to REF_MAX frames)
set -euo pipefail
cd "$(dirname "$0")/.."
B=${LIDAR_MCAP_BIN:-target/release/lidar-mcap}
PY=${PYTHON:-.venv/bin/python}
REF=../shared/refbench/map_ref.py
REF_MAX=${REF_MAX:-150}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
rss() { grep "Maximum resident" "$1" | awk '{printf "%.0f", $6/1024}'; }
secs() { grep "Elapsed (wall" "$1" | awk '{print $8}'; }
echo "| frames | tool | map points | wall | peak RSS MiB |"
echo "| ---: | --- | ---: | --- | ---: |"
for n in "${@:-50 500}"; do
  for frames in $n; do
    "$B" simulate "$work/sim$frames" --frames "$frames" --seed 11 > /dev/null 2>&1
    "$B" ingest semantickitti "$work/sim$frames" --sequence 00 -o "$work/in$frames.mcap" 2> /dev/null
    /usr/bin/time -v "$B" map "$work/in$frames.mcap" "$work/out$frames.mcap" 2> "$work/t.txt" > /dev/null
    pts="$(grep -o "→ [0-9]* map points" "$work/t.txt" | grep -o "[0-9]*") ($(grep -o "build [0-9.]* s, crops [0-9.]* s" "$work/t.txt"))"
    echo "| $frames | lidar-mcap map (build + crops + write) | $pts | $(secs "$work/t.txt") | $(rss "$work/t.txt") |"
    if [ "$frames" -le "$REF_MAX" ]; then
      for mode in open3d first; do
        /usr/bin/time -v "$PY" "$REF" "$work/sim$frames/sequences/00" --voxel-mode "$mode" > "$work/r.json" 2> "$work/t.txt"
        pts=$("$PY" -c "import json,sys; d=json.load(open(sys.argv[1])); print(d['map_points'], '(build', d['build_s'], 's, crops', d['crop_s'], 's)')" "$work/r.json")
        echo "| $frames | map_ref.py --voxel-mode $mode | $pts | $(secs "$work/t.txt") | $(rss "$work/t.txt") |"
      done
    fi
    rm -rf "$work/sim$frames" "$work"/*.mcap
  done
done
