#!/usr/bin/env bash
# Rebuild the PickCube camera policy (a PixelModularPolicy: an ensemble of CNN cube estimators from the 128 px base
# camera + a state policy on clean demos and DART rollouts labelled by the state-only expert) from scratch on CPU,
# on the two cores: one process records the expert frames and fits estimators while the other records the DART
# data and trains the state policy, then joins the fits (busy cells are waited for, so the two split them). The
# frames (400 expert episodes), the ensemble size and the rounds were chosen on validation seeds 300000..300049
# (docs/results.md, "A PickCube camera policy that grasps"). Measured parts here, one core each: the expert frames
# 16 min, the state data + state policy + its check 29 min, each estimator fit 9-11 min. It is a reproduce output,
# not in the wheel (the wheel's 30 MB budget holds the ARX checkpoints).
# Usage: bash scripts/pixel_modular_pick_cube.sh [FITS] [ROUNDS] [OUT]
set -euo pipefail
FITS="${1:-5}"  # the validation choice
ROUNDS="${2:-0}"
OUT="${3:-runs/pick_cube_camera_policy}"
RUN="${RUN:-runs/pixel_modular_pce}"
DT="${DT_GYM:-.venv/bin/dt-gym}"
ARGS=(--out "$RUN" --episodes 50 --seed 300000 --threads 1 --record-episodes 400 --frame-every 4
      --policy-input-noise 0.01 0.01 0.05 0.5 0.5)  # cube x, y, z (m), cos / sin 4 yaw: see docs/results.md
read -r -a EXTRA <<< "${EXTRA_ARGS:-}"  # more flags for every call (a smoke run: EXTRA_ARGS="--demos 1 ...")
ARGS+=("${EXTRA[@]}")
mkdir -p "$(dirname "$RUN")"
"$DT" exp pixel-modular "${ARGS[@]}" --estimator-fits "$FITS" --stage perception &
"$DT" exp pixel-modular "${ARGS[@]}" --stage control
"$DT" exp pixel-modular "${ARGS[@]}" --estimator-fits "$FITS" --stage perception
wait
"$DT" exp pixel-modular "${ARGS[@]}" --estimator-fits "$FITS" --estimator-rounds "$ROUNDS" --export "$OUT"
echo "PickCube camera policy written to $OUT (PixelModularPolicy.from_pretrained('$OUT'))"
