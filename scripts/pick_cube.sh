#!/usr/bin/env bash
# The bring-your-own-env results of docs/results.md: ManiSkill 3's own PickCube-v1 (Panda, one camera) through
# dt_gym.envs.foreign.ForeignEnvAdapter, for both action layouts (pd_joint_delta_pos, pd_ee_delta_pose).
# Per layout: expert demos (past success) + noisy trials + held-out trials, the trajectory-guided and action-only
# policies, the kinematic-prior GRU world model (dt-gym reproduce --suite pick_cube_<layout>), the world-model table
# against FK, and the closed-loop table unrefined vs refined on held-out seeds. Resumable: finished stages are skipped.
#   bash scripts/pick_cube.sh [EPISODES]      (default 50 closed-loop episodes per variant)
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
BIN=.venv/bin
EPISODES=${1:-50}
for L in joint ee; do
  R=runs/pick_cube_$L
  ENV=dt_gym/PickCube-$([ $L = joint ] && echo JointDelta || echo EEDelta)-v0
  $BIN/dt-gym reproduce --suite pick_cube_$L --out $R --workers 2 --jobs 2 --threads 2
  [ -f $R/wm_table/table.md ] || $BIN/dt-gym eval-wm --data $R/data/heldout_*.h5 --models fk $R/world_model \
      --windows 2048 --out $R/wm_table
  [ -f $R/eval/results.md ] || $BIN/dt-gym eval --env $ENV --policy $R --variants traj,dt_paper,dt,random \
      --episodes $EPISODES --seed 100000 --num-envs 1 --threads 1 --env-kwargs '{"image_size": 64}' --out $R/eval
done
