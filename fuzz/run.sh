#!/usr/bin/env bash
# Fuzz every parser with cargo-fuzz (libFuzzer, AddressSanitizer) on seed corpora made from the
# fixtures, then print a table of executions and crashes per target.
#
#   bash fuzz/run.sh [SECONDS]            # each target for SECONDS (default 20): the CI smoke pass
#   RUNS=1000000 bash fuzz/run.sh          # each target for a number of executions instead
#   TARGETS="point_cloud kitti_text" bash fuzz/run.sh 60
#
# Needs the nightly toolchain and `cargo install cargo-fuzz`. A crash leaves its input in
# fuzz/artifacts/TARGET/ and makes this script exit 1; turn each into a regression test.
set -euo pipefail
seconds=${1:-20}
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/.." && pwd)
targets=${TARGETS:-"mcap_stream mcap_summary point_cloud frame_transform kitti_binary kitti_text model_loader"}
cd "$here"

# Seeds: a small simulated drive run through ingest and map, its messages, the fixtures' files,
# and a tiny model.
bin="$root/target/release/lidar-mcap"
[[ -x $bin ]] || (cd "$root" && cargo build --release --quiet)
python=${PYTHON:-$root/.venv/bin/python}
seeds=$(mktemp -d)
trap 'rm -rf "$seeds"' EXIT
"$bin" simulate "$seeds/sim" --frames 2 --azimuth-steps 8 --seed 1 > /dev/null 2>&1
"$bin" ingest semantickitti "$seeds/sim" -o "$seeds/scans.mcap" > /dev/null 2>&1
"$bin" map "$seeds/scans.mcap" "$seeds/map.mcap" > /dev/null 2>&1
"$bin" train "$seeds/map.mcap" -o "$seeds/tiny.safetensors" --preset tiny --steps 1 > /dev/null 2>&1
for t in $targets; do mkdir -p "corpus/$t"; done
cp_seed() { [[ -d corpus/$1 ]] && cp "$2" "corpus/$1/$3"; return 0; }
cp_seed mcap_stream "$seeds/scans.mcap" scans.mcap
cp_seed mcap_stream "$seeds/map.mcap" map.mcap
cp_seed mcap_summary "$seeds/scans.mcap" scans.mcap
cp_seed mcap_summary "$seeds/map.mcap" map.mcap
if [[ -x $python ]]; then
  "$python" - "$seeds/map.mcap" "$here/corpus" <<'EOF'
import os, sys
from mcap.reader import make_reader
src, corpus = sys.argv[1], sys.argv[2]
seen = {}
with open(src, "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages():
        target = {"foxglove.PointCloud": "point_cloud", "foxglove.FrameTransform": "frame_transform"}.get(schema.name)
        if target and os.path.isdir(os.path.join(corpus, target)) and seen.get(channel.topic, 0) < 2:
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            with open(os.path.join(corpus, target, f"{channel.topic.strip('/').replace('/', '_')}-{seen[channel.topic]}"), "wb") as out:
                out.write(message.data)
EOF
fi
sk="$root/fixtures/semantickitti-sim/sequences/00"
k360="$root/fixtures/kitti360-sim"
cp_seed kitti_binary "$(ls "$sk"/velodyne/*.bin | head -1)" scan.bin
cp_seed kitti_binary "$(ls "$sk"/labels/*.label | head -1)" scan.label
if [[ -d corpus/kitti_text ]]; then
  i=0
  for f in "$sk/calib.txt" "$sk/poses.txt" "$sk/times.txt" \
           "$k360"/data_3d_raw/*/velodyne_points/timestamps.txt "$k360"/data_poses/*/poses.txt \
           "$k360/calibration/calib_cam_to_velo.txt" "$k360/calibration/calib_cam_to_pose.txt"; do
    { printf "\\x$(printf %02x $i)"; head -c 4096 "$f"; } > "corpus/kitti_text/seed-$i"
    i=$((i + 1))
  done
fi
if [[ -d corpus/model_loader ]]; then
  sidecar="$seeds/tiny.json"
  len=$(stat -c %s "$sidecar")
  python3 -c "import struct,sys; sys.stdout.buffer.write(struct.pack('<I', $len))" > corpus/model_loader/tiny
  cat "$sidecar" "$seeds/tiny.safetensors" >> corpus/model_loader/tiny
fi

# Run.
limit=(-max_total_time="$seconds")
[[ -n ${RUNS:-} ]] && limit=(-runs="$RUNS")
status=0
summary=${SUMMARY:-$here/summary.md}
printf '| target | executions | seconds | crashes |\n| --- | ---: | ---: | ---: |\n' > "$summary"
for t in $targets; do
  log="$here/artifacts/$t.log"
  mkdir -p "artifacts/$t"
  start=$(date +%s)
  # Inputs up to 1 MiB for the MCAP readers; the model loader gets the sidecar and the start of
  # the weights (building a network per input is its cost); the rest are small by nature.
  case $t in
    mcap_*) max_len=131072 ;;
    model_loader) max_len=16384 ;;
    *) max_len=65536 ;;
  esac
  if cargo +nightly fuzz run -O "$t" "corpus/$t" -- "${limit[@]}" -rss_limit_mb=2048 \
      -max_len=$max_len -timeout=30 -print_final_stats=1 > "$log" 2>&1; then
    crashes=0
  else
    crashes=$(ls "artifacts/$t" | grep -c -E '^(crash|oom|timeout|leak)-' || true)
    [[ $crashes == 0 ]] && crashes="error (see $log)"
    status=1
  fi
  runs=$(grep -o 'stat::number_of_executed_units: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*$' || echo "?")
  printf '| %s | %s | %s | %s |\n' "$t" "$runs" "$(( $(date +%s) - start ))" "$crashes" >> "$summary"
done
cat "$summary"
exit $status
