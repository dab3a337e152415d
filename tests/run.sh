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
# cross-checks, imports only with it. python3-venv: the test environment on a Debian python.
pkgs=(pkg-config libfontconfig1-dev fonts-dejavu-core libusb-1.0-0)
python3 -c 'import ensurepip' 2> /dev/null || pkgs+=(python3-venv)
command -v npm > /dev/null || pkgs+=(npm)
bash scripts/debian-packages.sh "${pkgs[@]}"
# The Python tests write drives, completions and a venv under the temporary folder (0.65 GiB
# at their peak, passing tests' files going as they end); a full disk fails them one by one,
# minutes in, with "No space left on device". Say so first.
# A failed run's folder (pytest keeps the newest) is counted as free: pytest removes it first.
tmp=${TMPDIR:-/tmp}
free_mib=$(df -Pm "$tmp" 2> /dev/null | awk 'NR == 2 { print $4 }' || true)
kept_mib=$(du -sm "$tmp/pytest-of-$(id -un)" 2> /dev/null | cut -f1 || true)
if [ -n "$free_mib" ] && [ $((free_mib + ${kept_mib:-0})) -lt 1536 ]; then
  echo "tests: only ${free_mib} MiB free under $tmp; the tests need about 1.5 GiB there (set TMPDIR to a roomier folder)" >&2
  exit 1
fi
# Cargo's own progress shows: the first build compiles every dependency; later ones take seconds.
echo "tests: building (the first build takes about 10 minutes on 2 cores)" >&2
cargo test --release
PY=${PYTHON:-.venv/bin/python}
if [ ! -x "$PY" ]; then
  echo "tests: creating .venv (numpy, scipy, open3d, mcap, rosbags, rerun-sdk, ray, maturin, ...)" >&2
  python3 -m venv .venv
  .venv/bin/pip install -q --upgrade pip
  PY=.venv/bin/python
fi
# Idempotent, so an older .venv gets what the tests added since (a few seconds when satisfied).
"$PY" -m pip install -q -r tests/python/requirements.txt
# The wheel, once, in the same target folder (no second dependency build): the extension module
# and the CLI that cargo test ran. tests/python/test_wheel.py installs it into a fresh venv; the
# other Python tests import the same extension module (maturin's build of it, byte for byte the
# wheel's) from python/, where `maturin develop` would put it.
WHEEL=$(PYTHON="$PY" bash scripts/build-wheel.sh)
cp target/release/lib_native.so python/lidar_mcap/_native.abi3.so  # the wheel's own copy
# The TypeScript readers Foxglove uses (@mcap/core, protobufjs), pinned by package-lock.json.
if command -v npm > /dev/null; then
  if [ ! -d tests/node/node_modules/@mcap/core ]; then
    npm ci --prefix tests/node --no-audit --no-fund --loglevel=error > /dev/null
  fi
else
  echo "tests: npm not found: the @mcap/core reader test will be skipped" >&2
fi
export LIDAR_MCAP_BIN="$PWD/target/release/lidar-mcap"
export LIDAR_MCAP_WHEEL="$WHEEL"
export PYTHONPATH="$PWD/python${PYTHONPATH:+:$PYTHONPATH}"
export PATH="$(dirname "$PY"):$PATH"
"$PY" -m pytest -q -p no:dash tests/python
