#!/usr/bin/env bash
# The project's test command (README): every crate's unit tests, the end-to-end tests of the
# `hdsac` binary, and the interop checks with real external tools when their venv exists.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/hdsac-target}"
cargo test --workspace --locked "$@"
