#!/usr/bin/env bash
# Rebuild the PickCube camera policy (a PixelModularPolicy: a CNN cube estimator from the 128 px base camera + a
# state policy on clean demos and DART rollouts labelled by the state-only expert) from scratch on CPU, two
# processes on the two cores: the second fits the perception part while the first records the DART data. The
# estimator rounds (DAgger for perception) were chosen on validation seeds 300000..300049
# (docs/results/pixel_modular/); under an hour on 2 cores here. It is a reproduce output, not in the wheel (the
# wheel's 30 MB budget holds the ARX checkpoints).
# Usage: bash scripts/pixel_modular_pick_cube.sh [ROUNDS] [OUT]
set -euo pipefail
ROUNDS="${1:-1}"  # the validation choice
OUT="${2:-runs/pick_cube_camera_policy}"
RUN="${RUN:-runs/pixel_modular_pc}"
DT="${DT_GYM:-.venv/bin/dt-gym}"
NOISE=(--policy-input-noise 0.01 0.01 0.05 0.5 0.5)  # cube x, y, z (m), cos / sin 4 yaw: see docs/results.md
mkdir -p "$(dirname "$RUN")"
"$DT" exp pixel-modular --out "$RUN" --episodes 50 --seed 300000 --threads 1 "${NOISE[@]}" --stage perception &
"$DT" exp pixel-modular --out "$RUN" --episodes 50 --seed 300000 --threads 1 "${NOISE[@]}" --stage control
wait
"$DT" exp pixel-modular --out "$RUN" --episodes 50 --seed 300000 --threads 1 "${NOISE[@]}" \
  --estimator-rounds "$ROUNDS" --export "$OUT"
echo "PickCube camera policy written to $OUT (PixelModularPolicy.from_pretrained('$OUT'))"
