#!/usr/bin/env bash
# The default build must need nothing outside the Rust toolchain and crates.io: fails naming any
# `*-sys` crate in the default feature set's dependency tree (normal and build dependencies of
# every workspace member) that links a system library. Allowed: -sys crates that compile their C
# from the sources they ship (no system package) or bind the kernel/libc directly.
set -euo pipefail
cd "$(dirname "$0")/.."
# zstd-sys builds the zstd it vendors; linux-raw-sys binds the kernel ABI in Rust; dirs-sys
# reads home folders through libc.
ALLOWED='^(zstd-sys|linux-raw-sys|dirs-sys)$'
sys_crates="$(cargo tree --workspace --locked -e normal,build --prefix none -f '{p}' \
  | awk '{print $1}' | grep -E -- '-sys$' | sort -u || true)"
bad=""
for c in $sys_crates; do
  if ! [[ "$c" =~ $ALLOWED ]]; then
    bad="$bad $c"
  fi
done
if [ -n "$bad" ]; then
  echo "error: the default build pulls -sys crates that need system libraries:$bad" >&2
  echo "(put what needs them behind a cargo feature, as gilrs is behind \`gamepad\`)" >&2
  exit 1
fi
echo "== default build: no -sys crate needing a system library (seen: ${sys_crates//$'\n'/ })"
