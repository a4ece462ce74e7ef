#!/usr/bin/env bash
# The bring-your-own-env results of docs/results.md: ManiSkill 3's own PickCube-v1 (Panda, one camera) through
# dt_gym.envs.foreign.ForeignEnvAdapter, for both action layouts (pd_joint_delta_pos, pd_ee_delta_pose).
# Per layout: expert demos (past success) + noisy trials + held-out trials, the kinematic-prior GRU world model and
# the trajectory-guided policy (dt-gym reproduce --suite pick_cube_<layout> --policies traj: the action-only
# ablation is left out to fit the two layouts into ~2 h on 2 cores), the world-model table against FK, and the
# closed-loop table (unrefined, dt_gym's default refiner, the paper's rule, a random candidate) on held-out seeds
# 100000+. Resumable: finished stages are skipped.
#   bash scripts/pick_cube.sh [EPISODES] [LAYOUT ...]     (default: 50 episodes per variant; layouts joint ee)
#   CORES=1 bash scripts/pick_cube.sh 50 joint & CORES=1 bash scripts/pick_cube.sh 50 ee   (both at once, 2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
BIN=.venv/bin
EPISODES=${1:-50}
shift || true
LAYOUTS=${*:-joint ee}
CORES=${CORES:-2}
for L in $LAYOUTS; do
  case $L in joint) ENV=dt_gym/PickCube-JointDelta-v0 ;; ee) ENV=dt_gym/PickCube-EEDelta-v0 ;;
    *) echo "pick_cube.sh: unknown layout '$L' (joint or ee)" >&2; exit 2 ;; esac
  R=runs/pick_cube_$L
  $BIN/dt-gym reproduce --suite pick_cube_$L --out $R --workers $CORES --jobs $CORES --threads $CORES \
      --policies traj
  [ -f $R/wm_table/table.md ] || $BIN/dt-gym eval-wm --data $R/data/heldout_*.h5 --models fk $R/world_model \
      --windows 2048 --out $R/wm_table
  [ -f $R/eval/results.md ] || $BIN/dt-gym eval --env $ENV --policy $R \
      --variants traj,dt,dt_paper,random --episodes $EPISODES --seed 100000 --num-envs 1 \
      --threads 1 --env-kwargs '{"image_size": 64}' --out $R/eval
done
