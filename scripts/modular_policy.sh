#!/usr/bin/env bash
# Rebuild the shipped modular camera policy (dt_gym/assets/checkpoints/modular) from scratch on CPU, one thread per
# job. PickPlace and OpenDrawer: the state-ceiling study's DART state policy, and per task an estimator on the
# shipped image policy's frozen camera features refit over rounds of its own rollouts (4 rounds for PickPlace, 2 for
# OpenDrawer, chosen on validation seeds). CloseDrawer (docs/preregistration/modular_shipped_{3,4,5}.md): two float16
# estimator fits on 400 expert episodes + 2 rounds of the demos-only state policy's rollouts, behind its own state
# policy: the demos-only recipe on 480 clean demos per task, stored at float16. Hours on 2 cores: the demos, the DART
# data and CloseDrawer's 400-episode rounds dominate (a task's estimator rounds took 10-40 min on one core here).
# Usage: bash scripts/modular_policy.sh [OUT]
set -euo pipefail
OUT="${1:-runs/modular_checkpoint}"
DT="${DT_GYM:-.venv/bin/dt-gym}"
"$DT" exp state-ceiling --arms state_dart state_demos --tasks pick_place --out runs/state_ceiling --threads 1
for task_rounds in pick_place:4 open_drawer:2; do
  task="${task_rounds%:*}"
  "$DT" exp modular-policy --task "$task" --estimator-rounds "${task_rounds#*:}" --out "runs/modular_$task" \
    --threads 1 --state-policy runs/state_ceiling/models/state_dart --export "$OUT.parts"
done
"$DT" exp modular-policy --task close_drawer --estimator-rounds 2 --record-episodes 400 --estimator-fits 2 \
  --out runs/modular_close_drawer --threads 1 --state-policy runs/state_ceiling/models/state_demos \
  --export "$OUT.parts" --export-state-policy-dtype float16 --export-estimator-dtype float16
"$DT" exp state-ceiling --arms state_demos --demos 480 --tasks close_drawer --out runs/state_ceiling_480 --threads 1
# those parts with CloseDrawer's state policy swapped for the 480-demo one, run on validation seeds and exported
"$DT" exp modular-eval --checkpoint "$OUT.parts" --tasks close_drawer --arms modular --threads 1 \
  --task-state-policy close_drawer=runs/state_ceiling_480/models/state_demos --task-state-policy-dtype float16 \
  --out runs/modular_close_drawer_eval --export "$OUT"
echo "modular camera policy written to $OUT (dt-gym exp modular-eval --checkpoint $OUT evaluates it)"
