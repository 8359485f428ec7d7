#!/usr/bin/env bash
# Learning actually happens (issue 4), end to end through the real file formats:
#  1. a simulated-human session (random novice, the expert takes over) is recorded to MCAP,
#     ingested into a replay table, and H-DSAC is trained offline on it; the held-out critic
#     values at human vs novice actions are printed (summary.json: heldout_q_human/_novice);
#  2. expert drives (with small action noise, DART-style, so the data shows recoveries) on
#     scenarios disjoint from `test` are recorded and ingested, BC is trained
#     on them and evaluated on `test`.
# Usage: scripts/learning-check.sh [OUT_DIR]   (env: HDSAC_STEPS, BC_STEPS, EXPERT_EPISODES, EXPERT_NOISE)
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-runs/learning-check}"
hdsac_steps="${HDSAC_STEPS:-5000}"
bc_steps="${BC_STEPS:-40000}"
expert_episodes="${EXPERT_EPISODES:-100}"
mkdir -p "$out"
cargo build --release --locked --quiet
bin="${CARGO_TARGET_DIR:-target}/release/hdsac"

echo "== 1. simulated-human session -> MCAP -> replay table -> H-DSAC"
"$bin" sim --scenarios train --episodes 20 --driver random --takeover --seed 7 \
  --record "$out/human.mcap"
"$bin" ingest "$out/human.mcap" -o "$out/human-replay"
"$bin" inspect "$out/human-replay"
"$bin" train --algo hdsac --replay "$out/human-replay" --steps "$hdsac_steps" \
  --holdout-every 5 -o "$out/hdsac"

echo "== 2. expert drives (seeds 2000.., disjoint from test) -> BC -> eval on test"
"$bin" sim --scenarios "2000..$((2000 + expert_episodes - 1))" --episodes "$expert_episodes" \
  --driver expert --action-noise "${EXPERT_NOISE:-0.1}" --record "$out/expert.mcap"
"$bin" ingest "$out/expert.mcap" -o "$out/expert-replay"
"$bin" train --algo bc --replay "$out/expert-replay" --steps "$bc_steps" -o "$out/bc"
"$bin" eval --ckpt "$out/bc" --scenarios test
