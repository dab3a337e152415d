#!/usr/bin/env bash
# The project's test command: Rust unit + integration tests, then the Python bindings and the
# cross-checks against independent implementations (Python mcap, rerun, numpy/scipy/open3d).
# Sets itself up on a fresh Debian machine: installs the Debian packages the build and the
# reference implementations need (as root, through apt-get) and creates .venv from
# tests/python/requirements.txt when it is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
# pkg-config + libfontconfig1-dev + fonts-dejavu-core: plotters renders plot text through
# fontconfig (build and run time). libusb-1.0-0: open3d, the reference for the metrics
# cross-checks, imports only with it.
need=()
for pkg in pkg-config libfontconfig1-dev fonts-dejavu-core libusb-1.0-0; do
  dpkg -s "$pkg" > /dev/null 2>&1 || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get > /dev/null; then
    echo "tests: installing ${need[*]}" >&2
    DEBIAN_FRONTEND=noninteractive apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" > /dev/null
  else
    echo "tests: missing Debian packages: ${need[*]}; run: sudo apt-get install ${need[*]}" >&2
    exit 1
  fi
fi
cargo test --release
# The extension module, built into the same target folder (no second dependency build), then
# placed next to the Python sources exactly where `maturin develop` would put it.
cargo build --release -p lidar-mcap-python
cp target/release/lib_native.so python/lidar_mcap/_native.abi3.so
PY=${PYTHON:-.venv/bin/python}
if [ ! -x "$PY" ]; then
  python3 -m venv .venv
  .venv/bin/pip install -q --upgrade pip
  .venv/bin/pip install -q -r tests/python/requirements.txt
  PY=.venv/bin/python
fi
export LIDAR_MCAP_BIN="$PWD/target/release/lidar-mcap"
export PYTHONPATH="$PWD/python${PYTHONPATH:+:$PYTHONPATH}"
export PATH="$(dirname "$PY"):$PATH"
"$PY" -m pytest -q -p no:dash tests/python
