"""Memory soak: does a long run grow? Resident memory over many episodes and many refinements.

Two phases, one process, the shipped checkpoints, one torch thread:

1. ``--episodes`` short episodes (``--steps`` steps each, so 2 replans of 8 actions) of
   ``dt_gym/ArxLift-OpenDrawer-v0`` driven by the policy with dt_gym's default refiner (the proposal + 7 policy
   samples scored by world-model consensus): env resets, rendering, policy sampling, refinement;
2. ``--refines`` steps of the refine wrapper (:class:`dt_gym.wrappers.DTRefineWrapper` with the default refiner and a
   sampler) on one long episode, resetting when it ends.

RSS (``/proc/self/status`` ``VmRSS``) is sampled every ``--every`` units after a warm-up; the report gives the
first and last samples after warm-up, the growth between them, and the slope of a least-squares line per 1000
units (a leak grows linearly; allocator noise does not). Writes ``soak.json`` and ``soak.md`` to ``--out``.

    python benchmarks/soak_memory.py --out docs/results/soak
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import numpy as np
import torch

__all__ = ["rss_mb", "trend", "main"]


def rss_mb() -> float:
    """Resident set size of this process in MB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def trend(samples: list[tuple[int, float]], warmup: int) -> dict:
    """``{"first_mb", "last_mb", "growth_mb", "slope_mb_per_1000", "peak_mb"}`` of ``(unit, rss)`` samples after
    ``warmup`` units."""
    pts = [(u, m) for u, m in samples if u >= warmup]
    if len(pts) < 2:
        raise ValueError(f"trend: need two samples after the warm-up of {warmup}, got {len(pts)}")
    u, m = np.array(pts, dtype=float).T
    slope = float(np.polyfit(u, m, 1)[0]) * 1000
    return {"first_mb": round(m[0], 1), "last_mb": round(m[-1], 1), "growth_mb": round(m[-1] - m[0], 1),
            "slope_mb_per_1000": round(slope, 2), "peak_mb": round(float(m.max()), 1), "samples": len(pts)}


def soak_episodes(episodes: int, steps: int, every: int, progress: bool = True) -> list[tuple[int, float]]:
    import gymnasium as gym
    from tqdm.auto import tqdm

    import dt_gym  # noqa: F401
    from dt_gym.policy import DreamTrajectoryPolicy

    policy = DreamTrajectoryPolicy.from_bundle(variant="dt")
    env = gym.make("dt_gym/ArxLift-OpenDrawer-v0", image_size=policy.config.image_size[0], max_episode_steps=steps)
    samples = []
    for e in tqdm(range(episodes), desc="soak episodes", disable=not progress):
        obs, info = env.reset(seed=e)
        policy.reset(seed=e)
        done = False
        while not done:
            action, _ = policy.predict(obs, instruction=info["instruction"])
            obs, _, term, trunc, _ = env.step(action)
            done = term or trunc
        if e % every == 0 or e == episodes - 1:
            samples.append((e + 1, rss_mb()))
    env.close()
    return samples


def soak_refines(refines: int, every: int, progress: bool = True) -> list[tuple[int, float]]:
    import gymnasium as gym
    from tqdm.auto import tqdm

    import dt_gym  # noqa: F401
    from dt_gym.models.world_models import load_world_model
    from dt_gym.policy import DreamTrajectoryPolicy
    from dt_gym.refine import RefinerConfig
    from dt_gym.wrappers import ChunkedActionWrapper, DTRefineWrapper

    policy = DreamTrajectoryPolicy.from_bundle(variant="traj")
    bundle = dt_gym.bundle.resolve_bundle()
    wm = load_world_model(bundle.require("world_model", "soak"), embodiment=policy.embodiment)
    base = ChunkedActionWrapper(gym.make("dt_gym/ArxLift-OpenDrawer-v0", image_size=policy.config.image_size[0]),
                                16, 8)
    state = {}

    def sampler(obs, n):
        return policy.bind_sampler(obs, state["instruction"]).sample(n)[0][0].numpy()

    env = DTRefineWrapper(base, wm, config=RefinerConfig(), sampler=sampler)
    obs, info = env.reset(seed=0)
    state["instruction"] = info["instruction"]
    samples = []
    for k in tqdm(range(refines), desc="soak refines", disable=not progress):
        chunk, plan = policy.predict_chunk(obs, instruction=state["instruction"])
        obs, _, term, trunc, info = env.step({"actions": chunk, "trajectory": plan})
        if term or trunc:
            obs, info = env.reset(seed=k)
            state["instruction"] = info["instruction"]
        if k % every == 0 or k == refines - 1:
            samples.append((k + 1, rss_mb()))
    env.close()
    return samples


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--steps", type=int, default=16, help="steps per soak episode (2 replans)")
    p.add_argument("--refines", type=int, default=500)
    p.add_argument("--every", type=int, default=25)
    p.add_argument("--warmup", type=int, default=50, help="units before the trend is measured")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.time()
    ep = soak_episodes(args.episodes, args.steps, args.every)
    rf = soak_refines(args.refines, args.every)
    result = {"episodes": {"n": args.episodes, "steps_each": args.steps, "rss": ep,
                           **trend(ep, min(args.warmup, args.episodes // 2))},
              "refines": {"n": args.refines, "rss": rf, **trend(rf, min(args.warmup, args.refines // 2))},
              "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
              "wall_s": round(time.time() - t0, 1)}
    md = ["| phase | units | RSS after warm-up MB | RSS at the end MB | growth MB | slope MB / 1000 units |",
          "|---|---|---|---|---|---|"]
    for name in ("episodes", "refines"):
        r = result[name]
        md.append(f"| {name} | {r['n']} | {r['first_mb']} | {r['last_mb']} | {r['growth_mb']} | "
                  f"{r['slope_mb_per_1000']} |")
    md.append(f"\npeak RSS {result['peak_rss_mb']} MB; wall {result['wall_s']} s")
    text = "\n".join(md)
    print(text)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "soak.json").write_text(json.dumps(result, indent=1))
        (out / "soak.md").write_text(text + "\n")
    return result


if __name__ == "__main__":
    main()
