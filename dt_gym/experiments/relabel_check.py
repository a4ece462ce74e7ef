"""``dt-gym exp relabel-check``: do the state-only expert labels say what the expert does, and do they recover?

    dt-gym exp relabel-check --episodes 20 --out runs/relabel_check

* **Agreement** (clean expert episodes, seeds from ``--seed0``): before the expert acts on a state, the labeller
  (``env.unwrapped.make_labeller()``) labels the same state. A step agrees on the grip when both grip commands have
  the same sign, and on the motion when every base, lift and arm channel is within ``--tol`` (normalized units) of
  the expert's. The expert's fixed waits (settle, close, release) are where the two part: the labeller ends a wait
  when the state says it is over (the arm has caught up, the fingers have stopped), one to three steps apart.
* **Recovery** (seeds from ``--recovery-seed0``): the noise-injected expert (``--noise``) acts for ``K ~ U[--k-min,
  --k-max]`` steps, then ``--random-steps`` smooth random motions (the grip held, as :class:`ExpertNoise`'s
  perturbations do), then the labeller alone until success or the env's step limit. On a state it cannot label the
  robot holds still (grip unchanged) and waits; ``--patience`` such steps in a row end the episode as a failure.
  Episodes that succeed before the switch are reported apart, not counted. With ``--policy CKPT`` a learned policy
  drives the steps before the switch instead (``--random-steps 0``): the labeller then takes over from the states
  DAgger rollouts visit (a missed grasp, a handle lost mid-pull).
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from dt_gym.cli_args import OneLineParser, nonnegative_int, positive_int
from dt_gym.evaluation.stats import format_rate
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["agreement", "recovery", "RecoveryEpisode", "main", "DEFAULT_IDS"]

DEFAULT_IDS = ("dt_gym/ArxLift-PickPlace-v0", "dt_gym/ArxLift-OpenDrawer-v0", "dt_gym/ArxLift-CloseDrawer-v0")


def _env(env_id: str, images: bool = False):
    import gymnasium as gym

    import dt_gym  # noqa: F401  (registers the ids)

    return gym.make(env_id, **({"image_size": 64} if images else {"obs_mode": "state"}))


def agreement(env_id: str, seeds, tol: float = 0.3, make_labeller=None) -> dict:
    """Label every state of the clean expert's episodes and compare with what the expert did there.

    ``make_labeller(env)`` (default: the env's own) lets a test check a broken labeller fails. Returns
    ``{"steps", "grip", "motion", "motion_0.1", "unlabelable", "phases": {expert phase: {...}}}`` (fractions of the
    labelled steps; ``unlabelable`` counts the states the labeller refused, by reason)."""
    from dt_gym.envs.errors import LabelUnavailable

    env = _env(env_id)
    grip, motion, tight, unl = [], [], [], Counter()
    phases: dict = defaultdict(lambda: {"steps": 0, "grip": 0, "motion": 0})
    try:
        labeller = make_labeller(env) if make_labeller is not None else env.unwrapped.make_labeller()
        for seed in seeds:
            obs, info = env.reset(seed=seed)
            expert = env.unwrapped.make_expert(seed=seed)
            while True:
                try:
                    label = labeller.label(obs, info)
                except LabelUnavailable as e:
                    label = None
                    unl[e.reason] += 1
                action = expert.act(obs, info)
                if label is not None:
                    d = float(np.abs(label[:-1] - action[:-1]).max())
                    g = bool(np.sign(label[-1]) == np.sign(action[-1]))
                    grip.append(g), motion.append(d <= tol), tight.append(d <= 0.1)
                    ph = phases[expert.phase]
                    ph["steps"] += 1
                    ph["grip"] += g
                    ph["motion"] += d <= tol
                obs, _, _, truncated, info = env.step(action)
                if truncated or expert.done:  # on past success, as the demonstrations are recorded
                    break
    finally:
        env.close()
    n = max(len(grip), 1)
    return {"env_id": env_id, "tol": tol, "steps": len(grip), "grip": sum(grip) / n, "motion": sum(motion) / n,
            "motion_0.1": sum(tight) / n, "unlabelable": dict(unl), "phases": {k: dict(v) for k, v in phases.items()}}


@dataclass
class RecoveryEpisode:
    env_id: str
    seed: int
    switch: int  # step at which the labeller took over (after the noisy expert and the random motions)
    success: bool  # the task was solved after the switch
    before_switch: bool  # already solved before the switch (not a recovery; reported apart)
    steps: int  # env steps in all
    held: int  # labeller steps spent holding still on unlabelable states
    failure: str = ""  # "" | "timeout" | "unlabelable:<reason>"


def recovery(env_id: str, seeds, noise: str = "high", k_range: tuple[int, int] = (5, 50), random_steps: int = 8,
             random_scale: float = 0.5, patience: int = 10, progress: bool = False,
             policy=None) -> list[RecoveryEpisode]:
    """Perturb each episode (noisy expert, then random motions), then let the labeller alone finish it.

    ``policy`` (a :class:`~dt_gym.policy.DreamTrajectoryPolicy`): it drives the steps before the switch instead of
    the noisy expert, so the labeller takes over from the states a learned policy reaches (64x64 images)."""
    from dt_gym.envs.errors import LabelUnavailable
    from dt_gym.experts import ExpertNoise

    preset = ExpertNoise.preset(noise)
    env = _env(env_id, images=policy is not None)
    out = []
    try:
        labeller = env.unwrapped.make_labeller()
        for seed in tqdm(list(seeds), desc=f"recovery {env_id.split('/')[-1]}", disable=not progress, leave=False):
            rng = np.random.default_rng([seed, 7])
            switch = int(rng.integers(k_range[0], k_range[1] + 1))
            obs, info = env.reset(seed=seed)
            expert = env.unwrapped.make_expert(noise=None if preset.is_clean else preset, seed=seed)
            if policy is not None:
                policy.reset(seed=seed)
                instruction = info["instruction"]
            a0, a1 = (rng.uniform(-random_scale, random_scale, env.action_space.shape) for _ in range(2))
            t, held, waiting, failure, ended, before = 0, 0, 0, "timeout", False, False
            while not ended:
                if t < switch - random_steps:
                    a = expert.act(obs, info) if policy is None else policy.select_action(obs, instruction=instruction)
                elif t < switch:
                    w = (t - switch + random_steps) / max(random_steps - 1, 1)
                    a = np.clip((1 - w) * a0 + w * a1, -1, 1).astype(np.float32)
                    a[-1] = 1.0 if env.unwrapped.robot.finger_target > 0.022 else -1.0  # the grip as it is
                else:
                    try:
                        a, waiting = labeller.label(obs, info), 0
                    except LabelUnavailable as e:
                        waiting += 1
                        held += 1
                        if waiting >= patience:
                            failure, ended = f"unlabelable:{e.reason}", True
                            continue
                        a = np.zeros(env.action_space.shape, np.float32)
                        a[-1] = 1.0 if env.unwrapped.robot.finger_target > 0.022 else -1.0
                obs, _, terminated, truncated, info = env.step(a)
                t += 1
                if terminated and t <= switch:
                    before, ended = True, True
                elif terminated:
                    failure, ended = "", True
                elif truncated:
                    ended = True
            out.append(RecoveryEpisode(env_id, int(seed), switch, failure == "" and not before, before, t, held,
                                       "" if before else failure))
    finally:
        env.close()
    return out


def recovery_row(episodes: list[RecoveryEpisode]) -> dict:
    counted = [e for e in episodes if not e.before_switch]
    k = sum(e.success for e in counted)
    return {"rate": format_rate(k, len(counted)), "successes": k, "episodes": len(counted),
            "solved_before_switch": len(episodes) - len(counted),
            "failures": dict(Counter(e.failure for e in counted if not e.success))}


def main(argv: list[str] | None = None) -> int:
    p = OneLineParser(prog="dt-gym exp relabel-check", description=__doc__,
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ids", nargs="+", default=list(DEFAULT_IDS), help="env ids with a state-only labeller")
    p.add_argument("--episodes", type=positive_int, default=20, help="episodes per task for each check")
    p.add_argument("--seed0", type=nonnegative_int, default=300_000, help="first seed of the agreement episodes")
    p.add_argument("--recovery-seed0", type=nonnegative_int, default=310_000, help="first seed of the recoveries")
    p.add_argument("--tol", type=float, default=0.3, help="motion agreement tolerance (normalized action units)")
    p.add_argument("--noise", default="high", help="ExpertNoise preset before the switch")
    p.add_argument("--k-min", type=nonnegative_int, default=5)
    p.add_argument("--k-max", type=nonnegative_int, default=50)
    p.add_argument("--random-steps", type=nonnegative_int, default=8)
    p.add_argument("--random-scale", type=float, default=0.5)
    p.add_argument("--patience", type=positive_int, default=10)
    p.add_argument("--policy", default=None, help="a policy checkpoint that drives the steps before the switch "
                   "instead of the noisy expert (the labeller then recovers from a learned policy's states)")
    p.add_argument("--out", default=None, help="also write relabel_check.json (every episode) here")
    args = p.parse_args(argv)
    if args.k_max < max(args.k_min, args.random_steps):
        p.error("--k-max must be >= --k-min and >= --random-steps")
    t0, report = time.perf_counter(), {"args": vars(args), "agreement": [], "recovery": {}}
    policy = None
    if args.policy:
        from dt_gym.policy import DreamTrajectoryPolicy

        policy = DreamTrajectoryPolicy.from_pretrained(args.policy)
    lines = ["| env id | agreement steps | grip sign | motion within tol | motion within 0.1 | unlabelable | "
             "recovery success [Wilson 95%] | solved before switch | failures |", "|---" * 9 + "|"]
    for env_id in args.ids:
        ag = agreement(env_id, range(args.seed0, args.seed0 + args.episodes), args.tol)
        seeds = range(args.recovery_seed0, args.recovery_seed0 + args.episodes)
        eps = recovery(env_id, seeds, args.noise, (args.k_min, args.k_max), args.random_steps, args.random_scale,
                       args.patience, progress=True, policy=policy)
        row = recovery_row(eps)
        report["agreement"].append(ag)
        report["recovery"][env_id] = {**row, "episodes_detail": [asdict(e) for e in eps]}
        lines.append(f"| {env_id} | {ag['steps']} | {100 * ag['grip']:.1f}% | {100 * ag['motion']:.1f}% | "
                     f"{100 * ag['motion_0.1']:.1f}% | {sum(ag['unlabelable'].values())} | {row['rate']} | "
                     f"{row['solved_before_switch']} | {row['failures'] or '-'} |")
    table = "\n".join(lines)
    before = f"policy {args.policy}" if args.policy else f"noise {args.noise}"
    print(f"relabel check, {args.episodes} episodes per task and check, tol {args.tol}, {before} before the switch, "
          f"{time.perf_counter() - t0:.0f} s\n\n{table}")
    if args.out:
        from dt_gym.safe_io import atomic_write_text

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "relabel_check.json", json.dumps(report, indent=1))
        atomic_write_text(out / "relabel_check.md", table + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="relabel-check"))
