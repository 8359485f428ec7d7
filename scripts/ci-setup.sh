#!/usr/bin/env bash
# Tools the tests use that cargo test does not build: Python tools for the interop check
# (scripts/interop.py): the reference MCAP reader with its protobuf decoder, pyarrow and DuckDB.
# Pinned; skipped when the venv already has them. (The zenoh router the multi-host tests use is
# `hdsac router`, built with the workspace; the default build links no system library.)
set -euo pipefail

VENV="${HDSAC_VENV:-$HOME/.cache/hdsac-venv}"
PINS=(mcap==1.6.0 mcap-protobuf-support==0.6.0 pyarrow==26.0.1 duckdb==2.0.1 protobuf==7.37.0)
STAMP="$VENV/.hdsac-pins"

if [ -x "$VENV/bin/python" ] && [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "${PINS[*]}" ]; then
  echo "== python venv $VENV up to date"
  exit 0
fi
echo "== creating python venv $VENV"
python3 -m venv "$VENV"
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check "${PINS[@]}"
echo "${PINS[*]}" > "$STAMP"
