#!/usr/bin/env bash
# Tools the tests use that cargo test does not build:
# - zenohd, the zenoh router (the multi-host test runs workers and a learner through it),
#   built once with cargo install into a cache and skipped when that version is there;
# - libudev's headers and pkg-config, which gilrs (the wheel/gamepad input of `hdsac human`)
#   links against on Linux; installed with apt only when pkg-config cannot find libudev.
# - Python tools for the interop check (scripts/interop.py): the reference MCAP reader with its
#   protobuf decoder, pyarrow and DuckDB. Pinned; skipped when the venv already has them.
set -euo pipefail

# zenohd: the version of the workspace's zenoh (Cargo.lock), so router and sessions agree.
TOOLS="${HDSAC_TOOLS:-$HOME/.cache/hdsac-tools}"
ZENOHD_VERSION=1.10.2
if [ -x "$TOOLS/bin/zenohd" ] && "$TOOLS/bin/zenohd" --version 2>/dev/null | grep -q "v$ZENOHD_VERSION"; then
  echo "== zenohd $ZENOHD_VERSION in $TOOLS/bin up to date"
else
  # About 15 minutes on 2 cores, once; its own build folder so the workspace's stays clean.
  echo "== installing zenohd $ZENOHD_VERSION into $TOOLS (cargo install, once)"
  cargo install zenohd --locked --version "$ZENOHD_VERSION" --root "$TOOLS" \
    --target-dir "$TOOLS/build"
  rm -rf "$TOOLS/build"
fi

if ! pkg-config --exists libudev 2>/dev/null; then
  echo "== installing libudev-dev and pkg-config (gilrs)"
  SUDO=""
  if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libudev-dev pkg-config >/dev/null
else
  echo "== libudev-dev present"
fi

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
