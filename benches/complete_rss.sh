#!/usr/bin/env bash
# Peak RSS of `lidar-mcap complete` (embedded model, 1 step) on 10 and 100 scans of the same
# simulated drive: streaming means memory must not grow with the file length.
set -euo pipefail
cd "$(dirname "$0")/.."
B=${LIDAR_MCAP_BIN:-target/release/lidar-mcap}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
echo "| scans | input MB | wall | peak RSS MiB |"
echo "| ---: | ---: | --- | ---: |"
for n in 10 100; do
  "$B" simulate "$work/sim$n" --frames "$n" --seed 5 --azimuth-steps 512 > /dev/null 2>&1
  "$B" ingest semantickitti "$work/sim$n" -o "$work/in$n.mcap" 2> /dev/null
  /usr/bin/time -v "$B" complete "$work/in$n.mcap" "$work/out$n.mcap" --steps 1 --cfg 1 2> "$work/t.txt" > /dev/null
  mb=$(du -m "$work/in$n.mcap" | cut -f1)
  echo "| $n | $mb | $(grep 'Elapsed (wall' "$work/t.txt" | awk '{print $8}') | $(grep 'Maximum resident' "$work/t.txt" | awk '{printf "%.0f", $6/1024}') |"
done
