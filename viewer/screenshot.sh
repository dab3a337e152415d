#!/usr/bin/env bash
# Headless rerun screenshot of an MCAP with the lidar-mcap blueprint (README figure).
# Needs rerun-sdk, and Debian's xvfb + mesa-vulkan-drivers (software Vulkan).
# usage: viewer/screenshot.sh FILE.mcap OUT.png
set -euo pipefail
B=${LIDAR_MCAP_BIN:-target/release/lidar-mcap}
RERUN=${RERUN:-rerun}
"$B" view "$1" --rerun "$RERUN" --no-launch > /dev/null
rrd="${1%.mcap}.rrd"
xvfb-run -a -s "-screen 0 1600x900x24" "$RERUN" "$rrd" "${rrd%.rrd}.rbl" --screenshot-to "$2" --window-size 1600x900
