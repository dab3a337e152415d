#!/usr/bin/env bash
# `bench model` and `bench eval` of two lidar-mcap binaries in one run, interleaved (old, new,
# old, new, ...) so that machine noise hits both alike, and a table of each row's median over
# the rounds with the ratio new / old.
#
#   bash benches/compare_binaries.sh OLD_BINARY NEW_BINARY [ROUNDS] [A.bin B.bin]
#   BENCHES=eval bash benches/compare_binaries.sh ...     # only `bench eval` (or only model)
#
# Defaults: 3 rounds of `--runs 5` each, and the real KITTI frames 0 and 1 for `bench eval`.
# Rows are matched by name; a row only one binary has is listed with a blank ratio.
set -euo pipefail
old=${1:?old binary}
new=${2:?new binary}
rounds=${3:-3}
here=$(cd "$(dirname "$0")/.." && pwd)
data="$here/../shared/data/semantickitti-real/sequences/00/velodyne"
a=${4:-$data/000000.bin}
b=${5:-$data/000001.bin}
benches=${BENCHES:-model eval}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

for round in $(seq 1 "$rounds"); do
  for which in old new; do
    bin=${!which}
    for bench in $benches; do
      case $bench in
        model) "$bin" bench model --json > "$work/model.$which.$round.json" ;;
        eval) "$bin" bench eval "$a" "$b" --json > "$work/eval.$which.$round.json" ;;
      esac
    done
  done
  echo "round $round/$rounds done" >&2
done

python3 - "$work" "$rounds" $benches <<'EOF'
import glob, json, os, statistics, sys

work, rounds, benches = sys.argv[1], int(sys.argv[2]), sys.argv[3:]

def rows(path):
    text = open(path).read()
    data = json.loads(text) if text.strip().startswith("[") else [json.loads(l) for l in text.splitlines() if l.strip()]
    return {r["name"]: r for r in data}

for bench in benches:
    medians = {}
    units = {}
    for which in ["old", "new"]:
        per_row = {}
        for path in sorted(glob.glob(os.path.join(work, f"{bench}.{which}.*.json"))):
            for name, row in rows(path).items():
                per_row.setdefault(name, []).append(row["median"])
                units[name] = row.get("unit", "")
        medians[which] = {n: statistics.median(v) for n, v in per_row.items()}
    print(f"\n`bench {bench}`, median of {rounds} rounds (each the median of its runs)\n")
    print("| row | unit | old | new | new / old |")
    print("| --- | --- | --- | --- | --- |")
    names = list(medians["old"]) + [n for n in medians["new"] if n not in medians["old"]]
    for name in names:
        o, n = medians["old"].get(name), medians["new"].get(name)
        ratio = f"{n / o:.3f}" if o and n else ""
        fmt = lambda v: "" if v is None else f"{v:.4g}"
        print(f"| {name} | {units.get(name, '')} | {fmt(o)} | {fmt(n)} | {ratio} |")
EOF
