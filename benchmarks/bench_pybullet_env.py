"""Throughput of the PyBullet ARX LIFT env: steps/s with both cameras and without, and reset time.

Usage::

    python benchmarks/bench_pybullet_env.py                # 96x96 cameras, 5 repeats of 100 steps
    python benchmarks/bench_pybullet_env.py --image-size 128 --repeats 3

Each repeat resets with a new seed and times ``--steps`` env steps of smooth whole-body actions (base, lift,
arm and gripper all moving, so contacts and motors are exercised); the table reports the median over repeats
and the range. ``rgb`` renders the head and wrist cameras (PyBullet's TINY CPU renderer) on every step;
``state`` skips rendering.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np
from tqdm import tqdm

__all__ = ["bench", "main"]


def _actions(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None]
    a = 0.5 * np.sin(0.1 * t + rng.uniform(0, 2 * np.pi, (1, 11)))
    a[:, 10] = np.where(np.arange(n) % 40 < 20, 1.0, -1.0)
    return a.astype(np.float32)


def bench(env_id: str, obs_mode: str, image_size: int, steps: int, repeats: int) -> dict:
    """Median steps/s and reset seconds over ``repeats`` for one env configuration."""
    import gymnasium as gym

    import dt_gym  # noqa: F401  (registers the ids)

    env = gym.make(env_id, obs_mode=obs_mode, image_size=image_size, disable_env_checker=True).unwrapped
    rates, resets = [], []
    env.reset(seed=0)  # warm-up: imports and first URDF parse
    for r in tqdm(range(repeats), desc=f"{env_id} {obs_mode}", leave=False):
        t0 = time.perf_counter()
        env.reset(seed=r + 1)
        resets.append(time.perf_counter() - t0)
        acts = _actions(steps, r)
        t0 = time.perf_counter()
        for a in acts:
            env.step(a)
        rates.append(steps / (time.perf_counter() - t0))
    env.close()
    return {"env_id": env_id, "obs_mode": obs_mode, "rate": statistics.median(rates), "rate_min": min(rates),
            "rate_max": max(rates), "reset_ms": 1e3 * statistics.median(resets)}


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ids", nargs="+", default=["dt_gym/ArxLift-PickPlace-v0", "dt_gym/ArxLift-OpenDrawer-v0"])
    parser.add_argument("--image-size", type=int, default=96)
    parser.add_argument("--steps", type=int, default=100, help="env steps per repeat")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    rows = [bench(env_id, mode, args.image_size, args.steps, args.repeats)
            for env_id in args.ids for mode in ("rgb", "state")]
    lines = [f"Machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
             f"{os.cpu_count()} CPUs, Python {platform.python_version()}; "
             f"median of {args.repeats} x {args.steps} steps",
             "",
             "| env id | obs | image | env steps/s (median) | range | reset ms (median) |",
             "| --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        image = f"2 x {args.image_size}x{args.image_size}" if r["obs_mode"] == "rgb" else "none"
        lines.append(f"| {r['env_id']} | {r['obs_mode']} | {image} | {r['rate']:.1f} | "
                     f"{r['rate_min']:.1f}-{r['rate_max']:.1f} | {r['reset_ms']:.1f} |")
    table = "\n".join(lines)
    print(table)
    return table


if __name__ == "__main__":
    main()
