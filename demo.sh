#!/usr/bin/env bash
# The whole pipeline on data the tool makes itself (deterministic, seed 1001, never trained on):
# simulate a 40-scan drive → ingest → map (leave-one-out ground truth) → complete the first scans with the
# embedded model (the distilled student; the teacher in builds without it) and the embedded
# refiner → eval against the do-nothing baseline (the raw scan) on the same scans, and the coarse
# completion before refinement.
# Outputs go to demo/. STEPS (default: the model's, 4 for the embedded student; 1, 2, 4 or 8 for
# a student) and SCANS (default 2) trade time for quality.
set -euo pipefail
cd "$(dirname "$0")"
# plotters draws plot text through fontconfig: needed to build (pkg-config, the -dev package)
# and to run (a font).
bash scripts/debian-packages.sh pkg-config libfontconfig1-dev fonts-dejavu-core
# Cargo's own progress shows: the first build compiles every dependency (about 10 minutes on 2
# cores); later ones take seconds.
echo "demo: building (the first build takes about 10 minutes on 2 cores)" >&2
cargo build --release
B=target/release/lidar-mcap
SCANS=${SCANS:-2}
rm -rf demo && mkdir -p demo
$B simulate demo/sim --frames 40 --seed 1001
$B ingest semantickitti demo/sim --sequence 00 -o demo/scans.mcap
$B info demo/scans.mcap
# Leave-one-out: each scan is scored against the map of the other scans, not its own points.
$B map demo/scans.mcap demo/map.mcap --leave-one-out
$B complete demo/map.mcap demo/completed.mcap ${STEPS:+--steps "$STEPS"} --limit "$SCANS"
echo "== raw scan (do-nothing baseline), coarse completion (the diffusion model's output) and"
echo "   completion (refined) vs leave-one-out ground truth, first $SCANS scans"
$B eval demo/completed.mcap --max-scans "$SCANS" \
  --prediction /velodyne/points --prediction /completion/coarse --prediction /completion/points
$B eval demo/completed.mcap --max-scans "$SCANS" --plot demo/cd.png > /dev/null
echo "view: $B view demo/completed.mcap   (or open it in Foxglove with viewer/foxglove-layout.json)"
