"""Measure scripted-expert success per task over N seeds and print a markdown table with Wilson 95% intervals.

Usage::

    dt-gym exp expert-success --episodes 100                       # the ARX LIFT analogue's tasks
    dt-gym exp expert-success --episodes 30 --noise low medium high
    dt-gym exp expert-success --suite fetch --episodes 50          # the Fetch set-table scene's six subtasks

One experiment for every env with a scripted expert (``make_expert``): each episode records its success, its
length, why it failed (``force limit``: MS-HAB's cumulative force budget; ``timeout``), the fruit of a
pick-and-place episode, and the odometry error where the env reports the true base pose. ARX episodes end when
the expert's script does; Fetch episodes run on after it (MS-HAB's success also needs the robot back at rest).

Every episode ``i`` uses ``env.reset(seed=seed + i)`` and the expert seed ``seed + i``, so a row is
reproducible. Experts run through ``env.step`` of ``gym.make(id)`` (with its ``max_episode_steps``) exactly as
the collector drives them; ``--obs-mode state`` (default) skips rendering, which does not change the physics.
"""

from __future__ import annotations

import platform
import time
from collections import defaultdict
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from dt_gym.evaluation.stats import format_rate
from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main
from dt_gym.experts import ExpertNoise

__all__ = ["ExpertSuccessArgs", "EpisodeResult", "run_expert_episodes", "success_table", "main", "DEFAULT_IDS"]

DEFAULT_IDS = ("dt_gym/ArxLift-PickPlace-v0", "dt_gym/ArxLift-OpenDrawer-v0", "dt_gym/ArxLift-CloseDrawer-v0")
SUITES = {"arx": DEFAULT_IDS,
          "fetch": tuple(f"dt_gym/FetchSetTable-{t}-v0" for t in ("PickApple", "PickBowl", "OpenFridge", "CloseFridge",
                                                                 "OpenDrawer", "CloseDrawer"))}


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
    failure: str = ""  # "" (success), "force limit" (MS-HAB's cumulative force budget) or "timeout"


def run_expert_episodes(env_id: str, episodes: int, noise: str = "none", seed0: int = 0,
                        env_kwargs: dict | None = None, progress: bool = True,
                        stop_at_script_end: bool | None = None) -> list[EpisodeResult]:
    """Run the env's expert for ``episodes`` seeds; returns one :class:`EpisodeResult` per episode.
    ``stop_at_script_end``: end an episode when the expert's script does (default: ARX yes, ManiSkill no)."""
    import gymnasium as gym

    import dt_gym  # noqa: F401  (registers the ids)

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    preset = ExpertNoise.preset(noise)
    if stop_at_script_end is None:
        stop_at_script_end = "ArxLift" in env_id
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
                # ARX: success once reached; MS-HAB (Fetch): success is the final step's (the robot must end at rest
                # and within the force budget)
                success = (success or bool(info["is_success"])) if stop_at_script_end else bool(info["is_success"])
                if "base_pose_true" in info:  # the ARX analogue reports its true base pose: odometry error
                    true = np.asarray(info["base_pose_true"])[:2]
                    est_err.append(np.linalg.norm(np.asarray(info["base_pose"])[:2] - true))
                    raw_err.append(np.linalg.norm(np.asarray(info.get("base_pose_measured", np.full(3, np.nan)))[:2]
                                                  - true))
                if terminated or truncated or (stop_at_script_end and expert.done):
                    break
            failure = "" if success else (
                "force limit" if not info.get("cumulative_force_within_limit", True) else "timeout")
            results.append(EpisodeResult(env_id, seed, noise, success, steps, str(info.get("fruit", "")),
                                         time.perf_counter() - t0, float(np.mean(est_err)) if est_err else np.nan,
                                         float(np.mean(raw_err)) if raw_err else np.nan, failure))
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
    odometry = any(np.isfinite(r.odom_error) for r in results)
    lines = ["| env id | noise | variant | success [Wilson 95%] (n) | mean steps | max steps | s / episode | "
             + ("odometry xy error mm: filter / raw |" if odometry else "failures: force limit / timeout |"),
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for (env_id, noise, variant), rs in groups.items():
        k = sum(r.success for r in rs)
        steps = sum(r.steps for r in rs) / len(rs)
        secs = sum(r.seconds for r in rs) / len(rs)
        if odometry:
            last = (f"{1e3 * np.mean([r.odom_error for r in rs]):.2f} / "
                    f"{1e3 * np.mean([r.raw_odom_error for r in rs]):.2f}")
        else:
            last = (f"{sum(r.failure == 'force limit' for r in rs)} / "
                    f"{sum(r.failure == 'timeout' for r in rs)}")
        lines.append(f"| {env_id} | {noise} | {variant or 'all'} | {format_rate(k, len(rs))} | {steps:.1f} | "
                     f"{max(r.steps for r in rs)} | {secs:.2f} | {last} |")
    return "\n".join(lines)


@dataclass
class ExpertSuccessArgs(ExperimentArgs):
    """Flags of ``dt-gym exp expert-success``."""

    out: str = "runs/expert_success"  # output directory: cells/, expert_success.json (every episode) and .md
    episodes: int = 100  # seeds per env id and noise level
    seed: int = 0  # first seed
    suite: str = "arx"  # the ids to evaluate: arx or fetch (--ids: others)
    ids: tuple[str, ...] = ()  # env ids to evaluate (default: the --suite's)
    noise: tuple[str, ...] = ("none",)  # ExpertNoise presets: none low medium high
    obs_mode: str = "state"  # observation mode: state or rgb
    realism: str = "on"  # the ARX analogue's realism knobs: on or off

    def __post_init__(self):
        super().__post_init__()
        if self.suite not in SUITES:
            raise ValueError(f"suite must be one of {sorted(SUITES)}, got {self.suite!r}")
        for name, value, allowed in (("obs_mode", self.obs_mode, ("state", "rgb")),
                                     ("realism", self.realism, ("on", "off"))):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
        for n in self.noise:
            ExpertNoise.preset(n)  # an unknown preset is refused here, before any episode runs


def main(argv: list[str] | None = None) -> str:
    from dataclasses import asdict

    args = parse_experiment_args(ExpertSuccessArgs, argv, "dt-gym exp expert-success", __doc__)
    output = ExperimentOutput(args.out, "expert_success")
    store = output.store({"seed": args.seed, "obs_mode": args.obs_mode, "realism": args.realism})
    results = []
    t0 = time.perf_counter()
    for noise in args.noise:
        for env_id in args.ids or SUITES[args.suite]:
            kwargs = {"obs_mode": args.obs_mode}
            if "ArxLift" in env_id:  # the realism knobs are the ARX analogue's (the Fetch scene has none)
                kwargs["realism"] = args.realism

            def work(env_id=env_id, noise=noise, kwargs=kwargs):
                eps = run_expert_episodes(env_id, args.episodes, noise, args.seed, kwargs)
                return {"env_id": env_id, "noise": noise, "episodes": [asdict(r) for r in eps]}, None

            rec = store.run(f"{env_id.split('/')[-1]}_{noise}_n{args.episodes}", work)  # one cell per id and level
            if rec is None:
                raise RuntimeError(f"{env_id} [{noise}] is running in another process on {args.out}; wait for it")
            results += [EpisodeResult(**r) for r in rec["episodes"]]
    table = success_table(results)
    head = (f"Expert success, seeds {args.seed}..{args.seed + args.episodes - 1}, realism {args.realism}, "
            f"obs_mode {args.obs_mode}; {platform.platform()}, {time.perf_counter() - t0:.0f} s total\n")
    print(head)
    print(table)
    output.write({"args": args.to_dict(), "episodes": [asdict(r) for r in results]}, head + "\n" + table)
    return table


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="expert-success"))
