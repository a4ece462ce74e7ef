"""Success of the scripted whole-body Fetch experts on the six synthetic set-table subtasks.

Runs ``env.unwrapped.make_expert(noise)`` on ``dt_gym/FetchSetTable-<Task>-v0`` for seeds ``seed .. seed+N-1`` and
prints a markdown table: success rate with its Wilson 95% interval, mean episode length of the successes, and why
the failures failed (force limit exceeded / out of time). This measures our MS-HAB-compatible interface on a
synthetic scene, not MS-HAB.

Usage::

    python -m dt_gym.experiments.fetch_expert_success --episodes 50 --obs-mode state
    python -m dt_gym.experiments.fetch_expert_success --episodes 20 --noise medium --tasks PickApple OpenFridge
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from dt_gym.cli_args import OneLineParser
from dt_gym.evaluation.stats import format_rate, wilson_interval
from dt_gym.experiments.registry import run_experiment_main
from dt_gym.experts import ExpertNoise

__all__ = ["SubtaskResult", "run_subtask", "results_table", "main"]

TASKS = ("PickApple", "PickBowl", "OpenFridge", "CloseFridge", "OpenDrawer", "CloseDrawer")


@dataclass
class SubtaskResult:
    """Outcome of ``episodes`` expert episodes on one subtask."""

    env_id: str  # the gym id
    episodes: int  # number of episodes (seeds)
    successes: int  # episodes that ended in MS-HAB success
    force_failures: int  # episodes ended by the cumulative force limit
    timeouts: int  # episodes that ran out of the 200 steps
    mean_success_steps: float  # mean length of the successful episodes (nan if none)
    seconds: float  # wall time of the run
    failed_seeds: list[int]  # seeds that failed


def run_subtask(env_id: str, episodes: int, seed: int = 0, noise: ExpertNoise | None = None,
                obs_mode: str = "state", progress: bool = True) -> SubtaskResult:
    """Roll the scripted expert out on ``env_id`` for seeds ``seed .. seed + episodes - 1``."""
    import gymnasium as gym

    import dt_gym  # noqa: F401  (registers the ids)

    env = gym.make(env_id, obs_mode=obs_mode)
    t0 = time.perf_counter()
    successes = force = timeouts = 0
    steps, failed = [], []
    for s in tqdm(range(seed, seed + episodes), desc=env_id.split("/")[-1], disable=not progress, unit="ep"):
        obs, info = env.reset(seed=s)
        expert = env.unwrapped.make_expert(noise=noise, seed=s)
        t, done = 0, False
        while not done:  # the TimeLimit (200 steps) truncates
            obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
            t, done = t + 1, terminated or truncated
        if info["is_success"]:
            successes += 1
            steps.append(t)
        else:
            failed.append(s)
            if not info.get("cumulative_force_within_limit", True):
                force += 1
            else:
                timeouts += 1
    env.close()
    return SubtaskResult(env_id, episodes, successes, force, timeouts,
                         float(np.mean(steps)) if steps else float("nan"), time.perf_counter() - t0, failed)


def results_table(results: list[SubtaskResult], title: str) -> str:
    """Markdown table of :class:`SubtaskResult` rows (Wilson 95% intervals)."""
    lines = [f"### {title}", "", "| subtask | success [Wilson 95%] (n) | mean steps (successes) | force-limit fails | "
             "timeouts |", "| --- | --- | --- | --- | --- |"]
    for r in results:
        lines.append(f"| {r.env_id} | {format_rate(r.successes, r.episodes)} | {r.mean_success_steps:.0f} | "
                     f"{r.force_failures} | {r.timeouts} |")
    total = sum(r.successes for r in results)
    n = sum(r.episodes for r in results)
    lines.append(f"| all | {format_rate(total, n)} | | {sum(r.force_failures for r in results)} | "
                 f"{sum(r.timeouts for r in results)} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[SubtaskResult]:
    parser = OneLineParser(prog="dt-gym exp fetch-expert-success", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=50, help="seeds per subtask (default 50)")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS, help="subtasks to run")
    parser.add_argument("--noise", default="none", choices=["none", "low", "medium", "high"],
                        help="ExpertNoise preset")
    parser.add_argument("--obs-mode", default="state", choices=["state", "rgb"], help="env observation mode")
    parser.add_argument("--json", type=Path, default=None, help="also write the results as JSON here")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    noise = ExpertNoise.preset(args.noise)
    results = [run_subtask(f"dt_gym/FetchSetTable-{t}-v0", args.episodes, args.seed, noise, args.obs_mode)
               for t in args.tasks]
    title = (f"Scripted Fetch experts, synthetic set-table scene (MS-HAB-compatible interface, not MS-HAB); "
             f"noise={args.noise}, obs_mode={args.obs_mode}, seeds {args.seed}..{args.seed + args.episodes - 1}")
    print(results_table(results, title))
    print(f"\nmachine: {platform.platform()}, python {platform.python_version()}, "
          f"{sum(r.seconds for r in results):.0f} s total")
    if args.json is not None:
        payload = {"args": {k: str(v) for k, v in vars(args).items()},
                   "results": [asdict(r) | {"wilson95": wilson_interval(r.successes, r.episodes)} for r in results]}
        args.json.write_text(json.dumps(payload, indent=1))
    return results


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="fetch-expert-success"))
