#!/usr/bin/env bash
# Builds the wheel dist/lidar_mcap-VERSION-cp39-abi3-linux_x86_64.whl: the extension module
# (`import lidar_mcap`, `python -m lidar_mcap.ray`) and the cargo-built `lidar-mcap` CLI as a
# wheel script, which pip installs as the venv's `lidar-mcap` command: the binary itself, with no
# Python wrapper, so its exit codes, output, signals and pipes are the binary's own.
#   bash scripts/build-wheel.sh        # with .venv/bin/python (or $PYTHON), which needs maturin
# Prints the wheel's path on stdout (the builds talk on stderr).
# One build in target/: the CLI is `cargo build --release`'s, and maturin builds the extension
# there too. (A plain `cargo build -p lidar-mcap-python` and maturin set different PYO3_*
# variables, so alternating them rebuilds pyo3 and the library each time, 3 minutes here.)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
echo "wheel: building the CLI and the extension module (a cold build takes about 10 minutes on 2 cores)" >&2
cargo build --release --bin lidar-mcap
# maturin packs <module-name>.data/ (next to pyproject.toml) as the wheel's .data folder; pip
# installs .data/scripts/* into the venv's bin, executable. The copy lives only while this
# script runs, so a later `pip install .` never packs a stale CLI.
data=lidar_mcap._native.data
mkdir -p dist
tmp=$(mktemp -d dist/.build.XXXXXX)
trap 'rm -rf "$data" "$tmp"' EXIT
rm -rf "$data"
mkdir -p "$data/scripts"
cp target/release/lidar-mcap "$data/scripts/lidar-mcap"
# linux_x86_64, not manylinux: the CLI links libfontconfig (plotters draws plot text with it),
# which no manylinux policy allows; maturin's own audit looks at the extension module only and
# would call the wheel manylinux_2_34.
"$PY" -m maturin build --release --compatibility linux --interpreter "$PY" --out "$tmp" >&2
# Into dist/ only once whole; an older wheel of the same version is replaced.
whl=$(ls "$tmp"/*.whl)
mv -f "$whl" dist/
echo "$PWD/dist/$(basename "$whl")"
