#!/usr/bin/env bash
# Rebuild the shipped modular camera policy (dt_gym/assets/checkpoints/modular) from scratch on CPU, one thread per
# job: the state-ceiling study's DART state policy, then per task an estimator on the shipped image policy's frozen
# camera features, refit over rounds of its own rollouts (the shipped choice, made on validation seeds: 4 rounds for
# PickPlace, 2 for the drawers), evaluated on validation seeds 300000..300099 and exported. Hours on 2 cores: the
# state-ceiling demos and DART data dominate; each task's estimator rounds took 10-20 min on one core here.
# Usage: bash scripts/modular_policy.sh [OUT]
set -euo pipefail
OUT="${1:-runs/modular_checkpoint}"
DT="${DT_GYM:-.venv/bin/dt-gym}"
"$DT" exp state-ceiling --arms state_dart --tasks pick_place --out runs/state_ceiling --threads 1
for task_rounds in pick_place:4 open_drawer:2 close_drawer:2; do
  task="${task_rounds%:*}"
  "$DT" exp modular-policy --task "$task" --estimator-rounds "${task_rounds#*:}" --out "runs/modular_$task" \
    --threads 1 --state-policy runs/state_ceiling/models/state_dart --export "$OUT"
done
echo "modular camera policy written to $OUT (dt-gym exp modular-eval --checkpoint $OUT evaluates it)"
