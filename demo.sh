#!/usr/bin/env bash
# The whole pipeline on bundled data: the simulated SemanticKITTI fixture → ingest → map →
# complete (embedded model) → eval against the do-nothing baseline. Outputs go to demo/.
set -euo pipefail
cd "$(dirname "$0")"
cargo build --release --quiet
B=target/release/lidar-mcap
mkdir -p demo
$B ingest semantickitti fixtures/semantickitti-sim --sequence 00 -o demo/scans.mcap
$B info demo/scans.mcap
$B map demo/scans.mcap demo/map.mcap
$B complete demo/map.mcap demo/completed.mcap --steps "${STEPS:-8}"
echo "== raw scan (do-nothing baseline) vs ground truth"
$B eval demo/completed.mcap --prediction /velodyne/points
echo "== completion vs ground truth"
$B eval demo/completed.mcap --plot demo/cd.png
echo "open demo/completed.mcap in Foxglove (layout: viewer/foxglove-layout.json), or: $B view demo/completed.mcap"
