#!/usr/bin/env bash
# Episode reproducibility across --num-envs, --batch-inference and Ray, and Ray's speed-up on this machine
# (docs/cluster.md). About 15 minutes on 2 cores; run it with nothing else on the machine.
#   bash scripts/measure_reproducibility.sh [OUT]
set -euo pipefail
cd "$(dirname "$0")/.."
B=.venv/bin/dt-gym
O=${1:-runs/repro}
E="--env dt_gym/ArxLift-OpenDrawer-v0 --seed 300000 --threads 1"
mkdir -p "$O"
# the same 20 episodes serially (one env, one thread) and on a local Ray instance with 2 workers, timed
T0=$(date +%s.%N); $B eval $E --variants dt --episodes 20 --num-envs 1 --out "$O/serial" > "$O/serial.log" 2>&1
T1=$(date +%s.%N); $B eval $E --variants dt --episodes 20 --backend ray --out "$O/ray" > "$O/ray.log" 2>&1
T2=$(date +%s.%N)
python3 -c "import json,sys; t0,t1,t2=map(float,sys.argv[1:]); json.dump({'episodes':20,'serial_s':t1-t0,'ray_s':t2-t1}, open('$O/speed.json','w'))" "$T0" "$T1" "$T2"
# batched inference vs rows one at a time: the same 50 episodes in 3 sub-envs, the two runs side by side
$B eval $E --variants traj,dt --episodes 50 --num-envs 3 --out "$O/exact3" > "$O/exact3.log" 2>&1 &
$B eval $E --variants traj,dt --episodes 50 --num-envs 3 --batch-inference --out "$O/batched3" > "$O/batched3.log" 2>&1
wait
.venv/bin/python benchmarks/reproducibility.py --runs "$O"
