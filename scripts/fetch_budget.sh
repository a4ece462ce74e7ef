#!/usr/bin/env bash
# The Fetch drawer policies at the larger budget of docs/results.md ("Fetch set-table scene"): both policies
# 12000 steps x batch 64 (16x the samples of scripts/fetch_drawers.sh), trained side by side on one core each,
# a snapshot every 3000 steps; the kinematic-prior GRU world model with its value head (as reproduce trains it)
# 3000 x 64; the trajectory-guided snapshots on validation seeds (300000+); the ablation on held-out seeds
# (100000+), 30 episodes per subtask and variant (the oracle 10).
# Resumable: finished stages are skipped, a killed training resumes from its last save.
#   bash scripts/fetch_budget.sh [OUT]      (default OUT: runs/fetch_budget; data in runs/reproduce_fetch)
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
BIN=.venv/bin
O=${1:-runs/fetch_budget}
R=runs/reproduce_fetch
D=$R/data
OD=dt_gym/FetchSetTable-OpenDrawer-v0
CD=dt_gym/FetchSetTable-CloseDrawer-v0
mkdir -p "$O"
# the same data as scripts/fetch_drawers.sh (40 clean demos, 8 noisy trials per noise level, per subtask)
$BIN/dt-gym reproduce --suite fetch --tasks open_drawer close_drawer --data-only --workers 1 --out $R

train_policy() {  # NAME [extra train-policy flags]
  local name=$1; shift
  [ -f "$O/$name/train_summary.json" ] && return 0
  local again=""
  if [ -f "$O/$name/train_state.pt" ]; then again=--resume; elif [ -e "$O/$name" ]; then again=--overwrite; fi
  $BIN/dt-gym train-policy --data $D/demos_open_drawer.h5 $D/demos_close_drawer.h5 --out "$O/$name" \
      --steps 12000 --batch-size 64 --lr 0.0003 --val-every 1000 --save-every 3000 --threads 1 \
      $again "$@"
}
train_policy policy_traj & a=$!
train_policy policy_action_only --no-trajectory-guidance & b=$!
wait $a; wait $b  # (a bare `wait` would hide a failed job from set -e)

[ -f "$O/world_model/train_summary.json" ] || $BIN/dt-gym train-wm --data $D/wm_*drawer*.h5 $D/demos_*drawer.h5 \
    --arch gru --kinematic-prior --value-head --out "$O/world_model" --steps 3000 --batch-size 64 --val-every 500 \
    --threads 1 \
    $( [ -e "$O/world_model" ] && echo --overwrite ) & a=$!
# validation curve of the trajectory-guided snapshots (10 episodes per subtask and snapshot)
$BIN/python -m dt_gym.experiments.budget_curve --run "$O" --policies policy_traj --tasks $OD $CD --episodes 10 \
    --seed 300000 --threads 1 --out "$O/budget_curve" & b=$!
wait $a; wait $b
$BIN/dt-gym eval-wm --data $D/heldout_*drawer*.h5 --models fk "$O/world_model" --windows 4096 --out "$O/wm_table"

# held-out ablation (it resumes its own partial table), one subtask per core; the oracle (a simulator replay per
# candidate and replan, ~1 min per episode) on 10 episodes
pids=()
for t in open_drawer:$OD close_drawer:$CD; do
  $BIN/python -m dt_gym.experiments.ablation --bundle "$O" --tasks ${t#*:} \
      --variants action_only,traj,dt,dt_paper,random,oracle --episodes 30 --oracle-episodes 10 --num-envs 1 \
      --threads 1 --out "$O/ablation_${t%%:*}" & pids+=($!)
done
for p in "${pids[@]}"; do wait $p; done
# each score alone over the default's candidates, and a random one of the paper's AR(1) perturbations
pids=()
for t in open_drawer:$OD close_drawer:$CD; do
  $BIN/python -m dt_gym.experiments.ablation --bundle "$O" --tasks ${t#*:} \
      --variants score_plan,score_value,score_coherence,score_smooth,random_perturb --episodes 30 --num-envs 1 \
      --threads 1 --out "$O/ablation_${t%%:*}_scores" & pids+=($!)
done
for p in "${pids[@]}"; do wait $p; done
$BIN/python -m dt_gym.experiments.ablation --merge "$O"/ablation_{open,close}_drawer{,_scores} --tasks $OD $CD \
    --out "$O/ablation"
