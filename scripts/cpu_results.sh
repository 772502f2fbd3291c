#!/usr/bin/env bash
# The CPU-scale reproduction committed under docs/results/: train the lr-cpu and pnorm-cpu studies
# (states mode, walker walk; 24 minutes on 2 quiet cores, 2026-12-15) and write their tables and figures.
#   bash scripts/cpu_results.sh [DB_URL]      # default sqlite:///cpu-results.db
#   SEEDS=3 bash scripts/cpu_results.sh       # fewer seeds (the same runs as the first 3 of 5)
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl} RAY_USAGE_STATS_ENABLED=0
DB=${1:-sqlite:///cpu-results.db}
VS=.venv/bin/varstudy
SEEDS_FLAG=(); [ -n "${SEEDS:-}" ] && SEEDS_FLAG=(--seeds "$SEEDS")
$VS submit experiments.yaml --study lr-cpu "${SEEDS_FLAG[@]}" --db "$DB" --quiet
$VS submit experiments.yaml --study pnorm-cpu "${SEEDS_FLAG[@]}" --db "$DB" --quiet
bash scripts/write_cpu_results.sh "$DB"
