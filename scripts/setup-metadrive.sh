#!/usr/bin/env bash
# The Python venv of the MetaDrive bridge (bridges/metadrive): the real MetaDrive, zenoh, protobuf
# and pytest, every package at the exact version in bridges/metadrive/requirements.lock.
#
# Direct pins (the lock holds them and everything they pull in):
#   metadrive-simulator==0.4.3   the simulator (Python < 3.12)
#   eclipse-zenoh==1.10.2        the same zenoh as the Rust side (Cargo.lock: zenoh 1.10.2)
#   protobuf==7.37.0             message classes built from hdsac's descriptor set
#   numpy==2.4.6  pytest==9.2.0
#
# Idempotent: returns at once when the venv was built from the current lock. About 45 s and
# 1.2 GB on a fresh machine (the wheels are 200 MB, MetaDrive's alone 55 MB).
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

if [ -x "$VENV/bin/python" ] && [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ]; then
  echo "== metadrive venv $VENV up to date"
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
