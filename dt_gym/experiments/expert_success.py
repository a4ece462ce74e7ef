"""Measure scripted-expert success per task over N seeds and print a markdown table with Wilson 95% intervals.

Usage::

    python -m dt_gym.experiments.expert_success --episodes 100
    python -m dt_gym.experiments.expert_success --episodes 30 --noise low medium high

Every episode ``i`` uses ``env.reset(seed=seed0 + i)`` and the expert seed ``seed0 + i``, so a row is
reproducible. Experts run through ``env.step`` of ``gym.make(id)`` (with its ``max_episode_steps``) exactly as
the collector drives them; ``--obs-mode state`` (default) skips rendering, which does not change the physics.
"""

from __future__ import annotations

import argparse
import platform
import time
from collections import defaultdict
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from dt_gym.cli_args import OneLineParser
from dt_gym.evaluation.stats import format_rate
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["EpisodeResult", "run_expert_episodes", "success_table", "main", "DEFAULT_IDS"]

DEFAULT_IDS = ("dt_gym/ArxLift-PickPlace-v0", "dt_gym/ArxLift-OpenDrawer-v0", "dt_gym/ArxLift-CloseDrawer-v0")


@dataclass
class EpisodeResult:
    """Outcome of one expert episode."""

    env_id: str  # gymnasium id
    seed: int  # reset and expert seed
    noise: str  # ExpertNoise preset name
    success: bool  # is_success at any step
    steps: int  # env steps taken
    variant: str  # e.g. the fruit of a pick-and-place episode ("" otherwise)
    seconds: float  # wall time of the episode
    odom_error: float = float("nan")  # mean |base_pose - base_pose_true| in xy (m): the filter's estimate
    raw_odom_error: float = float("nan")  # the same for the raw measurement the filter fused (m)


def run_expert_episodes(env_id: str, episodes: int, noise: str = "none", seed0: int = 0,
                        env_kwargs: dict | None = None, progress: bool = True) -> list[EpisodeResult]:
    """Run the env's expert for ``episodes`` seeds; returns one :class:`EpisodeResult` per episode."""
    import gymnasium as gym

    import dt_gym  # noqa: F401  (registers the ids)
    from dt_gym.experts import ExpertNoise

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    preset = ExpertNoise.preset(noise)
    env = gym.make(env_id, **({"obs_mode": "state"} | (env_kwargs or {})))
    results = []
    try:
        for i in tqdm(range(episodes), desc=f"{env_id} [{noise}]", disable=not progress, leave=False):
            seed = seed0 + i
            t0 = time.perf_counter()
            obs, info = env.reset(seed=seed)
            expert = env.unwrapped.make_expert(noise=None if preset.is_clean else preset, seed=seed)
            success, steps, est_err, raw_err = bool(info["is_success"]), 0, [], []
            while True:
                obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
                steps += 1
                success = success or bool(info["is_success"])
                true = info["base_pose_true"][:2]
                est_err.append(np.linalg.norm(info["base_pose"][:2] - true))
                raw_err.append(np.linalg.norm(info.get("base_pose_measured", np.full(3, np.nan))[:2] - true))
                if terminated or truncated or expert.done:
                    break
            results.append(EpisodeResult(env_id, seed, noise, success, steps, str(info.get("fruit", "")),
                                         time.perf_counter() - t0, float(np.mean(est_err)), float(np.mean(raw_err))))
    finally:
        env.close()
    return results


def success_table(results: list[EpisodeResult], by_variant: bool = True) -> str:
    """Markdown table: one row per (env id, noise), plus per-variant rows (fruits) when ``by_variant``."""
    groups: dict[tuple[str, str, str], list[EpisodeResult]] = defaultdict(list)
    for r in results:
        groups[(r.env_id, r.noise, "")].append(r)
        if by_variant and r.variant:
            groups[(r.env_id, r.noise, r.variant)].append(r)
    lines = ["| env id | noise | variant | success [Wilson 95%] (n) | mean steps | max steps | s / episode | "
             "odometry xy error mm: filter / raw |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for (env_id, noise, variant), rs in groups.items():
        k = sum(r.success for r in rs)
        steps = sum(r.steps for r in rs) / len(rs)
        secs = sum(r.seconds for r in rs) / len(rs)
        odom = f"{1e3 * np.mean([r.odom_error for r in rs]):.2f} / {1e3 * np.mean([r.raw_odom_error for r in rs]):.2f}"
        lines.append(f"| {env_id} | {noise} | {variant or 'all'} | {format_rate(k, len(rs))} | {steps:.1f} | "
                     f"{max(r.steps for r in rs)} | {secs:.2f} | {odom} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> str:
    parser = OneLineParser(prog="dt-gym exp expert-success", description=__doc__,
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=100, help="seeds per env id and noise level")
    parser.add_argument("--ids", nargs="+", default=list(DEFAULT_IDS), help="env ids to evaluate")
    parser.add_argument("--noise", nargs="+", default=["none"], help="ExpertNoise presets: none low medium high")
    parser.add_argument("--seed0", type=int, default=0, help="first seed")
    parser.add_argument("--obs-mode", default="state", choices=["state", "rgb"])
    parser.add_argument("--realism", default="on", choices=["on", "off"], help="the env's realism knobs")
    parser.add_argument("--out", default=None, help="also write expert_success.json (every episode) and .md here")
    args = parser.parse_args(argv)
    results = []
    t0 = time.perf_counter()
    for noise in args.noise:
        for env_id in args.ids:
            results += run_expert_episodes(env_id, args.episodes, noise, args.seed0,
                                           {"obs_mode": args.obs_mode, "realism": args.realism})
    table = success_table(results)
    head = (f"Expert success, seeds {args.seed0}..{args.seed0 + args.episodes - 1}, realism {args.realism}, "
            f"obs_mode {args.obs_mode}; {platform.platform()}, {time.perf_counter() - t0:.0f} s total\n")
    print(head)
    print(table)
    if args.out:
        import json
        from dataclasses import asdict
        from pathlib import Path

        from dt_gym.safe_io import atomic_write_text

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "expert_success.json", json.dumps(
            {"args": vars(args), "episodes": [asdict(r) for r in results]}, indent=1))
        atomic_write_text(out / "expert_success.md", head + "\n" + table + "\n")
    return table


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="expert-success"))
