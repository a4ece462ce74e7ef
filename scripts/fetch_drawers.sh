#!/usr/bin/env bash
# The Fetch set-table results of docs/results.md: the drawer subtasks at a reduced budget that fits 2 CPU cores
# (Fetch episodes render at ~13 steps/s on lavapipe). Resumable: finished stages are skipped.
#   bash scripts/fetch_drawers.sh [OUT]      (default OUT: runs/fetch_drawers; data in runs/reproduce_fetch)
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
BIN=.venv/bin
O=${1:-runs/fetch_drawers}
R=runs/reproduce_fetch
D=$R/data
mkdir -p "$O"
# 40 clean demos, 8 noisy trials per noise level, 2 held-out trials per noise level, per subtask
$BIN/dt-gym reproduce --suite fetch --tasks open_drawer close_drawer --data-only --workers 1 --out $R
[ -f "$O/policy_traj/train_summary.json" ] || $BIN/dt-gym train-policy --data $D/demos_open_drawer.h5 \
    $D/demos_close_drawer.h5 --out "$O/policy_traj" --steps 1500 --batch-size 32 --val-every 250 --threads 1
[ -f "$O/policy_action_only/train_summary.json" ] || $BIN/dt-gym train-policy --data $D/demos_open_drawer.h5 \
    $D/demos_close_drawer.h5 --out "$O/policy_action_only" --no-trajectory-guidance --steps 1500 --batch-size 32 \
    --val-every 250 --threads 1
[ -f "$O/world_model/train_summary.json" ] || $BIN/dt-gym train-wm --data $D/wm_*drawer*.h5 $D/demos_*drawer.h5 \
    --arch gru --kinematic-prior --out "$O/world_model" --steps 1500 --batch-size 64 --val-every 250 --threads 1
$BIN/dt-gym eval-wm --data $D/heldout_*drawer*.h5 --models fk "$O/world_model" --windows 4096 --out "$O/wm_table"
$BIN/python -m dt_gym.experiments.ablation --bundle "$O" --tasks dt_gym/FetchSetTable-OpenDrawer-v0 \
    dt_gym/FetchSetTable-CloseDrawer-v0 --variants action_only,traj,dt,random,oracle --episodes 10 \
    --oracle-episodes 5 --num-envs 1 --threads 1 --out "$O/ablation"
# the architecture table on Fetch: diffusion, transformer, cross-attention, GRU at the same 1500-step budget
$BIN/python -m dt_gym.experiments.world_models architectures --run $R --out "$O/wm_architectures" --steps 1500
$BIN/dt-gym eval-wm --data $D/heldout_*drawer*.h5 --models fk "$O"/wm_architectures/wm_{diffusion,transformer,cross_attention,gru} \
    "$O/world_model" --windows 4096 --out "$O/wm_architectures_table"
