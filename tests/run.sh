#!/usr/bin/env bash
# The project's test command: Rust unit + integration tests, then the Python bindings and the
# cross-checks against independent implementations (Python mcap, rerun, numpy/scipy/open3d).
# Uses .venv if present (.ci/run creates it from tests/python/requirements.txt).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --release
# The extension module, built into the same target folder (no second dependency build), then
# placed next to the Python sources exactly where `maturin develop` would put it.
cargo build --release -p lidar-mcap-python
cp target/release/lib_native.so python/lidar_mcap/_native.abi3.so
PY=${PYTHON:-.venv/bin/python}
if [ ! -x "$PY" ]; then
  python3 -m venv .venv
  .venv/bin/pip install -q -r tests/python/requirements.txt
  PY=.venv/bin/python
fi
export LIDAR_MCAP_BIN="$PWD/target/release/lidar-mcap"
export PYTHONPATH="$PWD/python${PYTHONPATH:+:$PYTHONPATH}"
export PATH="$(dirname "$PY"):$PATH"
"$PY" -m pytest -q -p no:dash tests/python
