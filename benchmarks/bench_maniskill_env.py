"""Throughput of the synthetic Fetch set-table env (ManiSkill 3 / SAPIEN on the CPU): make and reset time, env
steps per second in state mode, with both 128x128 cameras, and with the non-rendering ``step_state``, plus the cost
of oracle chunk scoring (save / restore + replay). Prints a markdown table and the machine it ran on.

Usage::

    python benchmarks/bench_maniskill_env.py                     # PickApple, 300 state steps, 60 camera steps
    python benchmarks/bench_maniskill_env.py --task OpenDrawer --steps 500 --rgb-steps 100
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

import dt_gym  # noqa: F401  (registers the ids)


def _steps_per_s(step, n: int, rng: np.random.Generator, reset) -> float:
    actions = rng.uniform(-0.3, 0.3, (n, 13)).astype(np.float32)
    t0 = time.perf_counter()
    for i in tqdm(range(n), leave=False, desc="steps"):
        out = step(actions[i])
        if isinstance(out, tuple) and len(out) == 5 and (out[2] or out[3]):
            reset()
    return n / (time.perf_counter() - t0)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="PickApple", help="FetchSetTable subtask (PickApple, OpenDrawer, ...)")
    p.add_argument("--steps", type=int, default=300, help="steps timed in state mode")
    p.add_argument("--rgb-steps", type=int, default=60, help="steps timed with the two cameras")
    p.add_argument("--chunks", type=int, default=8, help="candidate chunks K for the oracle-scoring timing")
    p.add_argument("--horizon", type=int, default=8, help="chunk length H for the oracle-scoring timing")
    args = p.parse_args(argv)
    env_id = f"dt_gym/FetchSetTable-{args.task}-v0"
    rng = np.random.default_rng(0)
    rows = []

    t0 = time.perf_counter()
    env = gym.make(env_id, obs_mode="state")
    rows.append(("make, state mode (first in process)", f"{time.perf_counter() - t0:.2f} s"))
    t0 = time.perf_counter()
    for s in range(5):
        env.reset(seed=s)
    rows.append(("reset (mean of 5)", f"{(time.perf_counter() - t0) / 5 * 1000:.0f} ms"))
    u = env.unwrapped
    rows.append(("step, state mode", f"{_steps_per_s(env.step, args.steps, rng, env.reset):.0f} steps/s"))
    u.reset(seed=0)
    rows.append(("step_state (no rendering)", f"{_steps_per_s(u.step_state, args.steps, rng, u.reset):.0f} steps/s"))
    u.reset(seed=0)
    saved = u.save_state()
    cands = rng.uniform(-0.3, 0.3, (args.chunks, args.horizon, 13)).astype(np.float32)
    t0 = time.perf_counter()
    for k in range(args.chunks):
        u.restore_state(saved)
        for a in cands[k]:
            u.step_state(a)
    dt = time.perf_counter() - t0
    rows.append((f"oracle scoring K={args.chunks} x H={args.horizon} (restore + step_state)",
                 f"{dt * 1000:.0f} ms ({args.chunks * args.horizon / dt:.0f} steps/s)"))
    env.close()

    t0 = time.perf_counter()
    env = gym.make(env_id, obs_mode="rgb")
    rows.append(("make, 2 cameras 128x128 (shader 'minimal')", f"{time.perf_counter() - t0:.2f} s"))
    env.reset(seed=0)
    rows.append(("step, 2 cameras 128x128", f"{_steps_per_s(env.step, args.rgb_steps, rng, env.reset):.1f} steps/s"))
    env.close()

    import mani_skill
    import sapien
    import torch

    print(f"### {env_id} (synthetic scene, CPU physics, CPU rendering)\n")
    print("| measurement | value |\n| --- | --- |")
    for name, value in rows:
        print(f"| {name} | {value} |")
    print(f"\nmachine: {platform.platform()}, {os.cpu_count()} CPUs, python {platform.python_version()}, "
          f"torch {torch.__version__}, sapien {sapien.__version__}, mani_skill {mani_skill.__version__}, "
          f"render device: {_render_device_name()}")


def _render_device_name() -> str:
    try:
        import sapien

        sapien.render.RenderSystem(sapien.Device("cpu"))
        first = sapien.render.get_device_summary().splitlines()[0]  # e.g. "GPU: llvmpipe (LLVM 15.0.6, 256 bits)"
        return first.removeprefix("GPU: ")
    except Exception as e:  # report, do not fail the benchmark
        return f"unavailable ({e})"


if __name__ == "__main__":
    main()
