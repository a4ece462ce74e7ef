#!/usr/bin/env bash
# The Fetch drawer camera policies (docs/results.md, "A Fetch camera policy for the drawers"): per drawer and data
# scale (clean demos : DART episodes), the state half and the camera half side by side (one core each), then the
# estimator rounds on validation seeds; at the registered scale, the pre-registered held-out run
# (docs/preregistration/pixel_modular_fetch_*.md). Resumable: each run is a cell store under runs/.
# ~1 h per drawer at 1000:2000 on 2 cores (recording the 2000 DART episodes is ~30 min of it).
set -euo pipefail
cd "$(dirname "$0")/.."
DT=.venv/bin/dt-gym
SCALES=${SCALES:-"200:200 400:1000 1000:2000"}
for T in OpenDrawer CloseDrawer; do
  for scale in $SCALES; do
    demos=${scale%:*} dart=${scale#*:}
    A=(exp pixel-modular --env-id "dt_gym/FetchSetTable-$T-v0" --image-size 64 --demos "$demos" --dart-episodes "$dart"
       --dart-noise actuation --dart-labels intended --threads 1 --out "runs/fetch_camera_${T}_d${demos}_dart${dart}")
    if [ "$scale" = 200:200 ]; then  # the smallest scale: the state policy alone
      $DT "${A[@]}" --stage control
      continue
    fi
    $DT "${A[@]}" --stage control & control=$!
    $DT "${A[@]}" --stage perception & perception=$!
    wait "$control"; wait "$perception"  # either failing stops the script (set -e)
    rounds=1; [ "$T" = CloseDrawer ] && [ "$scale" = 1000:2000 ] && rounds=2
    for r in $(seq 0 "$rounds"); do $DT "${A[@]}" --estimator-rounds "$r"; done
    if [ "$scale" = 1000:2000 ]; then  # the registered configuration on the registered seeds
      $DT "${A[@]}" --estimator-rounds "$rounds" --seed 103300 --episodes 300
    fi
  done
done
