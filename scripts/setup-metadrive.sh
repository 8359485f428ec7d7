#!/usr/bin/env bash
# The Python venv of the MetaDrive bridge (bridges/metadrive): the real MetaDrive, zenoh, protobuf
# and pytest, every package at the exact version in bridges/metadrive/requirements.lock.
#
# Direct pins (the lock holds them and everything they pull in):
#   metadrive-simulator==0.4.3   the simulator (Python < 3.12)
#   eclipse-zenoh==1.10.2        the same zenoh as the Rust side (Cargo.lock: zenoh 1.10.2)
#   protobuf==7.37.0             message classes built from hdsac's descriptor set
#   numpy==2.4.6  pytest==9.2.0
#   maturin==1.16.0              builds the extension module below
#
# Then the extension module `hdsac_native` (bridges/metadrive/native: the sim crate's expert,
# simulated human and safety roll-out, train's policy and PolicyUpdate rules, pyo3), built from this checkout with maturin (release)
# and installed into the venv: the bridge's default simulated human.
#
# Idempotent: the venv is left alone when it was built from the current lock, the module when it
# was built from the current sources (sim/, train/, dataset/, schemas/, bridges/metadrive/native/).
# About 45 s and 1.2 GB for the venv on a fresh machine (the wheels are 200 MB, MetaDrive's alone
# 55 MB); the module's first release build (about 200 crates with train's arrow/parquet) took
# about 8 min on the 2-core machine under load.
#
#   HDSAC_METADRIVE_VENV    where the venv goes (default ~/.cache/hdsac-metadrive-venv)
#   HDSAC_METADRIVE_PYTHON  interpreter to build it from (default python3; 3.8 to 3.11)
set -euo pipefail
cd "$(dirname "$0")/.."

VENV="${HDSAC_METADRIVE_VENV:-$HOME/.cache/hdsac-metadrive-venv}"
PYTHON="${HDSAC_METADRIVE_PYTHON:-python3}"
LOCK=bridges/metadrive/requirements.lock
STAMP="$VENV/.hdsac-lock-sha256"
want="$(sha256sum "$LOCK" | cut -d' ' -f1)"

build_native() {
  local stamp="$VENV/.hdsac-native-sha256" sources
  # Everything the module is built from, hashed in a fixed order (a clean clone or an edited
  # file alike give the hash of what is on disk).
  sources="$( (find sim train dataset schemas bridges/metadrive/native -type f \( -name '*.rs' -o -name '*.proto' -o -name '*.toml' -o -name 'Cargo.lock' \) \
    -not -path '*/target/*' | LC_ALL=C sort | xargs sha256sum; rustc --version) | sha256sum | cut -d' ' -f1)"
  if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$sources" ] &&
    "$VENV/bin/python" -c 'import hdsac_native' 2>/dev/null; then
    echo "== hdsac_native up to date"
    return
  fi
  local started wheels
  started=$(date +%s)
  wheels="$(mktemp -d)"
  echo "== building hdsac_native (bridges/metadrive/native, release)"
  rm -f "$stamp"
  export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/hdsac-target}"
  "$VENV/bin/maturin" build --quiet --release --locked -m bridges/metadrive/native/Cargo.toml \
    --interpreter "$VENV/bin/python" -o "$wheels"
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps \
    --force-reinstall "$wheels"/hdsac_native-*.whl
  rm -rf "$wheels"
  "$VENV/bin/python" -c 'import hdsac_native'
  echo "$sources" > "$stamp"
  echo "== hdsac_native built in $(( $(date +%s) - started )) s"
}

if [ -x "$VENV/bin/python" ] && [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ]; then
  echo "== metadrive venv $VENV up to date"
  build_native
  exit 0
fi

if ! "$PYTHON" -c 'import sys; sys.exit(not ((3, 8) <= sys.version_info[:2] <= (3, 11)))'; then
  echo "error: metadrive-simulator 0.4.3 needs Python 3.8 to 3.11; $PYTHON is" \
    "$("$PYTHON" --version 2>&1). Set HDSAC_METADRIVE_PYTHON to one." >&2
  exit 1
fi

started=$(date +%s)
echo "== creating metadrive venv $VENV from $LOCK"
rm -f "$STAMP"
"$PYTHON" -m venv "$VENV"
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -r "$LOCK"
"$VENV/bin/python" -m pip check --disable-pip-version-check
# A smoke import: what the bridge needs, offline.
"$VENV/bin/python" -c 'import metadrive, zenoh, google.protobuf, numpy, pytest'
echo "$want" > "$STAMP"
echo "== metadrive venv ready in $(( $(date +%s) - started )) s, $(du -sh "$VENV" | cut -f1)"
build_native
