#!/usr/bin/env bash
# Makes sure the Debian packages named as arguments are installed: installs the missing ones with
# apt-get when run as root (as CI and a fresh container are), otherwise prints the apt-get line
# and exits 1. Sourced knowledge of why each is needed lives with the callers (demo.sh,
# tests/run.sh).
#
#   bash scripts/debian-packages.sh pkg-config libfontconfig1-dev
set -euo pipefail
need=()
for pkg in "$@"; do
  # `dpkg -s` also succeeds for a removed package whose config files remain: ask for the state.
  [ "$(dpkg-query -W -f='${Status}' "$pkg" 2> /dev/null)" = "install ok installed" ] || need+=("$pkg")
done
[ ${#need[@]} -eq 0 ] && exit 0
if [ "$(id -u)" = 0 ] && command -v apt-get > /dev/null; then
  echo "setup: installing Debian packages: ${need[*]}" >&2
  DEBIAN_FRONTEND=noninteractive apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" > /dev/null
else
  echo "setup: missing Debian packages: ${need[*]}; run: sudo apt-get install ${need[*]}" >&2
  exit 1
fi
