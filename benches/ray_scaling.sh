#!/usr/bin/env bash
# Sharded `complete` through Ray on this machine: 1, 2 and 4 shards against the unsharded run,
# all on one simulated drive in one session, rounds interleaved. Prints a markdown table: wall
# time (median of ROUNDS), its ratio to the unsharded run, the slowest shard, the merge, and
# each stage process's peak RSS; every sharded output is checked byte-identical to the unsharded.
#
#   bash benches/ray_scaling.sh [SCANS] [ROUNDS] [complete flags...]
#   bash benches/ray_scaling.sh 40 2                      # default model: student@8 + refiner
#   bash benches/ray_scaling.sh 40 3 --steps 1 --no-refine
set -euo pipefail
cd "$(dirname "$0")/.."
B=$(realpath "${LIDAR_MCAP_BIN:-target/release/lidar-mcap}")
PY=${PYTHON:-.venv/bin/python}
SCANS=${1:-40}
ROUNDS=${2:-2}
shift $(( $# > 2 ? 2 : $# ))
FLAGS=("$@")
CPUS=$(nproc)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
"$B" simulate "$work/sim" --frames "$SCANS" --seed 11 > /dev/null 2>&1
"$B" ingest semantickitti "$work/sim" -o "$work/in.mcap" 2> /dev/null
export LIDAR_MCAP_BIN=$B PYTHONPATH=$PWD/python
declare -A wall rss slow merge
for round in $(seq "$ROUNDS"); do
  /usr/bin/time -f "%e %M" -o "$work/t" "$B" complete "$work/in.mcap" "$work/full.mcap" "${FLAGS[@]}" 2> /dev/null
  read -r secs kib < "$work/t"
  wall[base]+="$secs "
  rss[base]=$((kib / 1024))
  for shards in 1 2 4; do
    # One shard gets every core; more shards get one core each, as many at a time as there are.
    per=$(( shards == 1 ? CPUS : 1 ))
    t0=$(date +%s.%N)
    "$PY" -m lidar_mcap.ray --num-cpus "$CPUS" --cpus-per-task "$per" --json complete \
      "$work/in.mcap" "$work/ray$shards.mcap" --shards "$shards" "${FLAGS[@]}" > "$work/r.json" 2> "$work/r.err" \
      || { cat "$work/r.err" >&2; exit 1; }
    t1=$(date +%s.%N)
    cmp -s "$work/ray$shards.mcap" "$work/full.mcap" || { echo "$shards shards: output differs" >&2; exit 1; }
    wall[$shards]+="$(printf "%.2f" "$(echo "$t1 - $t0" | bc)") "
    rss[$shards]=$("$PY" -c 'import json,sys; r=json.load(open(sys.argv[1])); print(round(max(s["peak_rss_mib"] for s in r["shards"])))' "$work/r.json")
    slow[$shards]+="$("$PY" -c 'import json,sys; r=json.load(open(sys.argv[1])); print(round(max(s["seconds"] for s in r["shards"]),1))' "$work/r.json") "
    merge[$shards]+="$("$PY" -c 'import json,sys; print(round(json.load(open(sys.argv[1]))["merge_seconds"],2))' "$work/r.json") "
  done
done
med() { tr ' ' '\n' | grep -v '^$' | sort -g | awk '{a[NR]=$1} END {print (NR%2 ? a[(NR+1)/2] : (a[NR/2]+a[NR/2+1])/2)}'; }
base=$(echo "${wall[base]}" | med)
echo "$SCANS scans, flags: ${FLAGS[*]:-(defaults)}, $CPUS CPUs, median of $ROUNDS rounds"
echo
echo "| run | wall s | / unsharded | slowest shard s | merge s | peak RSS per process MiB |"
echo "| --- | ---: | ---: | ---: | ---: | ---: |"
echo "| complete, unsharded ($CPUS threads) | $base | 1.00 | | | ${rss[base]} |"
for shards in 1 2 4; do
  w=$(echo "${wall[$shards]}" | med)
  per=$(( shards == 1 ? CPUS : 1 ))
  echo "| Ray, $shards shard(s) × $per CPU | $w | $(echo "scale=2; x = $w / $base; if (x < 1) print 0; x" | bc) | $(echo "${slow[$shards]}" | med) | $(echo "${merge[$shards]}" | med) | ${rss[$shards]} |"
done
