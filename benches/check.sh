#!/usr/bin/env bash
# `info --check` against Python's mcap reader with CRCs on the same file: every record read,
# chunk and data-section CRCs validated (`NonSeekingReader(validate_crcs=True)`, which also
# checks the summary CRC). RUNS interleaved runs of each; prints the medians of wall time and
# peak RSS, and the ratios. FILE defaults to the demo's 60 MB log (bash demo.sh makes it).
set -euo pipefail
cd "$(dirname "$0")/.."
FILE=${FILE:-demo/scans.mcap}
RUNS=${RUNS:-5}
B=${LIDAR_MCAP_BIN:-target/release/lidar-mcap}
PY=${PYTHON:-.venv/bin/python}
[ -f "$FILE" ] || { echo "check bench: $FILE not found (run bash demo.sh)" >&2; exit 1; }
py_check='import sys
from mcap.reader import NonSeekingReader
with open(sys.argv[1], "rb") as f:
    n = sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages())
print(n)'
measure() { /usr/bin/time -f "%e %M" "$@" 2>&1 >/dev/null | tail -1; }
ours=() theirs=()
for _ in $(seq "$RUNS"); do
  ours+=("$(measure "$B" info --check "$FILE")")
  theirs+=("$(measure "$PY" -c "$py_check" "$FILE")")
done
median() { sort -n | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}'; }
col() { printf '%s\n' "$@" | awk -v c="$COL" '{print $c}' | median; }
COL=1; ts=$(col "${ours[@]}"); tp=$(col "${theirs[@]}")
COL=2; ms=$(col "${ours[@]}"); mp=$(col "${theirs[@]}")
echo "| $(basename "$FILE") ($(du -m "$FILE" | cut -f1) MB), median of $RUNS | s | peak RSS MiB |"
echo "| --- | ---: | ---: |"
echo "| lidar-mcap info --check | $ts | $((ms / 1024)) |"
echo "| Python mcap NonSeekingReader(validate_crcs=True) | $tp | $((mp / 1024)) |"
echo "| ratio (ours / Python) | $(awk -v a="$ts" -v b="$tp" 'BEGIN{printf "%.2f", a/b}') | $(awk -v a="$ms" -v b="$mp" 'BEGIN{printf "%.2f", a/b}') |"
