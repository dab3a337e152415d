#!/usr/bin/env bash
# The project's test command: Rust unit + integration tests, then the Python cross-checks against
# independent implementations (Python mcap, rerun, numpy/scipy/open3d). Uses .venv if present.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --release
PY=${PYTHON:-.venv/bin/python}
if [ ! -x "$PY" ]; then
  python3 -m venv .venv
  .venv/bin/pip install -q -r tests/python/requirements.txt
  PY=.venv/bin/python
fi
export LIDAR_MCAP_BIN="$PWD/target/release/lidar-mcap"
export PATH="$(dirname "$PY"):$PATH"
"$PY" -m pytest -q tests/python
