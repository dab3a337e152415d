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
targets=${TARGETS:-"mcap_stream mcap_summary point_cloud frame_transform point_cloud2 tf_message kitti_binary kitti_text model_loader"}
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
  # ROS 2 seeds, serialized by rosbags (an independent CDR writer), in both byte orders.
  "$python" - "$here/corpus" <<'EOF' || true
import os, sys
import numpy as np
from rosbags.typesys import Stores, get_typestore
corpus = sys.argv[1]
ts = get_typestore(Stores.ROS2_HUMBLE)
T = ts.types
header = lambda frame: T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=5, nanosec=7), frame_id=frame)
fields = [T["sensor_msgs/msg/PointField"](name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(["x", "y", "z", "intensity"])]
cloud = T["sensor_msgs/msg/PointCloud2"](header=header("velodyne"), height=1, width=3, fields=fields, is_bigendian=False,
                                         point_step=16, row_step=48, data=np.arange(48, dtype=np.uint8), is_dense=False)
tf = T["tf2_msgs/msg/TFMessage"](transforms=[T["geometry_msgs/msg/TransformStamped"](
    header=header("map"), child_frame_id="base_link", transform=T["geometry_msgs/msg/Transform"](
        translation=T["geometry_msgs/msg/Vector3"](x=1.0, y=2.0, z=0.5),
        rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))])
for target, msg in [("point_cloud2", cloud), ("tf_message", tf)]:
    if os.path.isdir(os.path.join(corpus, target)):
        for little in (True, False):
            with open(os.path.join(corpus, target, f"seed-{'le' if little else 'be'}"), "wb") as out:
                out.write(bytes(ts.serialize_cdr(msg, msg.__msgtype__, little_endian=little)))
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
