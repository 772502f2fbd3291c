#!/usr/bin/env bash
# The main job on the embedded defaults: set up, submit the `quick` study (SQLite + local Ray),
# then print its results table and write its HTML report.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl} RAY_USAGE_STATS_ENABLED=0
VS=.venv/bin/varstudy
say() { printf '\033[1m[quick]\033[0m %s\n' "$*"; }
say "migrating the database (${VARSTUDY_DB:-sqlite:///varstudy.db})"
$VS db upgrade
say "training the quick study: baseline vs combined on walker walk (states), 3 seeds"
$VS submit experiments.yaml --study quick
say "results"
$VS report --study quick --table main
$VS report --study quick --html reports >/dev/null
say "HTML report: $(pwd)/reports/quick.html"
