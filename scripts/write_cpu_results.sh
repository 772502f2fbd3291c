#!/usr/bin/env bash
# Write the reports of the lr-cpu and pnorm-cpu studies from a database into docs/results/.
set -euo pipefail
cd "$(dirname "$0")/.."
DB=${1:-sqlite:///cpu-results.db}
VS=${VS:-.venv/bin/varstudy}
export COLUMNS=200  # wide tables in the text files
for study in lr-cpu pnorm-cpu; do
  out=docs/results/$study
  if ! table=$($VS report --study "$study" --table lr --format md --db "$DB"); then
    echo "[results] $study: no runs in $DB yet, skipped"; continue
  fi
  mkdir -p "$out"
  printf '%s\n' "$table" > "$out/table.md"
  $VS report --study "$study" --outliers --db "$DB" > "$out/outliers.txt" || true
  $VS sql "SELECT r.method, r.variant, r.seed, ROUND(AVG(t.mean_abs_action), 3) AS mean_abs_action,
                  ROUND(AVG(t.actor_grad_norm), 4) AS actor_grad_norm, MAX(f.mean_return) AS final_return
           FROM runs r JOIN study_runs s ON s.run_id = r.run_id AND s.study = :study
           JOIN traces t ON t.attempt_id = r.visible_attempt_id
           JOIN final_evals f ON f.run_id = r.run_id
           GROUP BY r.method, r.variant, r.seed ORDER BY r.method, r.variant, r.seed" \
      -p study "$study" --format markdown --db "$DB" > "$out/runs.md"
  for figure in learning-curves grid; do
    $VS report --study "$study" --figure "$figure" --task walker_walk --method baseline --out "$out" --db "$DB" || true
  done
  rm -f "$out"/*.pdf
done
