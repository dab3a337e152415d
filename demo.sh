#!/usr/bin/env bash
# The whole pipeline on data the tool makes itself (deterministic, seed 1001, never trained on):
# simulate a 40-scan drive → ingest → map (ground truth) → complete the first scans with the
# embedded model (the distilled student; the teacher in builds without it) and the embedded
# refiner → eval against the do-nothing baseline (the raw scan) on the same scans, and the coarse
# completion before refinement.
# Outputs go to demo/. STEPS (default 8: 1, 2, 4 or 8 for a student) and SCANS (default 2)
# trade time for quality.
set -euo pipefail
cd "$(dirname "$0")"
# plotters draws plot text through fontconfig: needed to build (pkg-config, the -dev package)
# and to run (a font).
bash scripts/debian-packages.sh pkg-config libfontconfig1-dev fonts-dejavu-core
cargo build --release --quiet
B=target/release/lidar-mcap
STEPS=${STEPS:-8}
SCANS=${SCANS:-2}
rm -rf demo && mkdir -p demo
$B simulate demo/sim --frames 40 --seed 1001
$B ingest semantickitti demo/sim --sequence 00 -o demo/scans.mcap
$B info demo/scans.mcap
$B map demo/scans.mcap demo/map.mcap
$B complete demo/map.mcap demo/completed.mcap --steps "$STEPS" --limit "$SCANS"
echo "== raw scan (do-nothing baseline) vs ground truth, first $SCANS scans"
$B eval demo/completed.mcap --prediction /velodyne/points --max-scans "$SCANS"
echo "== coarse completion (diffusion model, before refinement) vs ground truth, same scans"
$B eval demo/completed.mcap --prediction /completion/coarse --max-scans "$SCANS"
echo "== completion (refined) vs ground truth, same scans"
$B eval demo/completed.mcap --max-scans "$SCANS" --plot demo/cd.png
echo "view: $B view demo/completed.mcap   (or open it in Foxglove with viewer/foxglove-layout.json)"
