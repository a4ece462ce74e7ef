"""``dt-gym exp relabel-check``: do the state-only expert labels say what the expert does, and do they recover?

    dt-gym exp relabel-check --episodes 20 --out runs/relabel_check
    dt-gym exp relabel-check --ids dt_gym/FetchSetTable-OpenDrawer-v0 dt_gym/FetchSetTable-CloseDrawer-v0 ...

* **Agreement** (clean expert episodes, seeds from ``--seed``): before the expert acts on a state, the labeller
  (``env.unwrapped.make_labeller()``) labels the same state. A step agrees on the grip when both grip commands (the
  embodiment's ``gripper_action`` channel) have the same sign, and on the motion when every other channel (base,
  lift or torso, arm, head) is within ``--tol`` (normalized units) of the expert's. The expert's fixed waits
  (settle, close, release) are where the two part: the labeller ends a wait when the state says it is over (the arm
  has caught up, the fingers have stopped), one to three steps apart. ``--agreement-noise PRESET`` measures it off
  the clean path: on that preset's noise-injected expert episodes, against the action the expert meant at each state
  (``intended_action``; a preset without waypoint offsets, such as ``actuation``).
* **Recovery** (seeds from ``--recovery-seed``): the noise-injected expert (``--noise``) acts for ``K ~ U[--k-min,
  --k-max]`` steps, then ``--random-steps`` smooth random motions (the grip held, as :class:`ExpertNoise`'s
  perturbations do), then the labeller alone until success or the env's step limit. On a state it cannot label the
  robot holds still (grip unchanged) and waits; ``--patience`` such steps in a row end the episode as a failure.
  Episodes that succeed before the switch are reported apart, not counted; one that ends unsolved (the Fetch scene's
  force limit) fails as ``terminated_unsolved``. A late switch can leave the labeller less time than the whole
  script needs: ``--extra-steps N`` runs past the env's limit, and the table counts the successes within the limit
  apart, so a labeller that recovers too slowly is told from one that does not recover. With ``--policy CKPT`` a
  learned policy drives the steps before the switch instead (``--random-steps 0``): the labeller then takes over
  from the states DAgger rollouts visit (a missed grasp, a handle lost mid-pull).

One resumable cell per env id in ``OUT/cells/`` (processes sharing ``OUT`` split the env ids and wait for each
other's cells, so each writes the whole table); writes ``relabel_check.json`` (every episode) and ``.md``.
"""

from __future__ import annotations

import time
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass

import numpy as np
from tqdm.auto import tqdm

from dt_gym.evaluation.stats import format_rate
from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["RelabelCheckArgs", "agreement", "recovery", "RecoveryEpisode", "recovery_row", "report_table", "main",
           "DEFAULT_IDS"]

DEFAULT_IDS = ("dt_gym/ArxLift-PickPlace-v0", "dt_gym/ArxLift-OpenDrawer-v0", "dt_gym/ArxLift-CloseDrawer-v0")


def _env(env_id: str, images: bool = False, extra_steps: int = 0):
    import gymnasium as gym

    import dt_gym  # noqa: F401  (registers the ids)

    kw = {"image_size": 64} if images else {"obs_mode": "state"}
    if extra_steps:
        kw["max_episode_steps"] = gym.spec(env_id).max_episode_steps + extra_steps
    return gym.make(env_id, **kw)


def _grip_channel(env) -> int:
    """Index of the gripper channel of ``env``'s action (its embodiment's ``gripper_action``; else the last)."""
    from dt_gym.env_attrs import env_attr

    emb = env_attr(env, "embodiment")
    return int(emb.gripper_action[0]) if emb is not None and emb.gripper_action else env.action_space.shape[0] - 1


def _grip_as_it_is(env, last: np.ndarray | None, channel: int) -> float:
    """The grip command that keeps the gripper as it is: an ARX robot's finger target (its recoveries' committed
    numbers were measured so), else the last action's grip channel."""
    robot = getattr(env.unwrapped, "robot", None)
    if robot is not None and hasattr(robot, "finger_target"):
        return 1.0 if robot.finger_target > 0.022 else -1.0
    return float(last[channel]) if last is not None else 1.0


def agreement(env_id: str, seeds, tol: float = 0.3, make_labeller=None, noise: str = "") -> dict:
    """Label every state of the clean expert's episodes and compare with what the expert did there.

    ``noise`` (an ExpertNoise preset without waypoint offsets, e.g. ``"actuation"``): the expert's episodes are
    noise-injected and each label is compared with the action the expert *meant* there (``intended_action``, its
    clean closed-loop action at that state): agreement off the clean path, on the states DART and DAgger visit.

    ``make_labeller(env)`` (default: the env's own) lets a test check a broken labeller fails. Returns
    ``{"steps", "grip", "motion", "motion_0.1", "unlabelable", "phases": {expert phase: {...}}}`` (fractions of the
    labelled steps; ``unlabelable`` counts the states the labeller refused, by reason); with an expert that names the
    primitive it is in (the Fetch scene's ``primitive``), also ``"by_primitive": {"<primitive> / <labeller phase>":
    {"steps", "grip", "motion"}}`` (counts): where the two part, by what the script was doing."""
    from dt_gym.envs.errors import LabelUnavailable
    from dt_gym.experts import ExpertNoise

    env = _env(env_id)
    g_idx = _grip_channel(env)
    grip, motion, tight, unl = [], [], [], Counter()
    phases: dict = defaultdict(lambda: {"steps": 0, "grip": 0, "motion": 0})
    pairs: dict = defaultdict(lambda: {"steps": 0, "grip": 0, "motion": 0})  # (expert primitive, labeller phase)
    try:
        labeller = make_labeller(env) if make_labeller is not None else env.unwrapped.make_labeller()
        moves = np.arange(env.action_space.shape[0]) != g_idx
        for seed in seeds:
            obs, info = env.reset(seed=seed)
            expert = env.unwrapped.make_expert(seed=seed, noise=ExpertNoise.preset(noise) if noise else None)
            while True:
                try:
                    label = labeller.label(obs, info)
                except LabelUnavailable as e:
                    label = None
                    unl[e.reason] += 1
                executed = expert.act(obs, info)
                action = expert.intended_action if noise else executed
                if action is None:  # an expert that corrects noise by its waypoints, not per step (ARX)
                    raise ValueError(f"agreement_noise {noise!r}: the expert of {env_id} reports no "
                                     f"intended_action, so its noisy episodes have no meant action to compare with")
                if label is not None:
                    d = float(np.abs(label[moves] - action[moves]).max())
                    g = bool(np.sign(label[g_idx]) == np.sign(action[g_idx]))
                    grip.append(g), motion.append(d <= tol), tight.append(d <= 0.1)
                    # the expert's phase where it names one (ARX), else the one the labeller inferred (Fetch)
                    rows = [phases[getattr(expert, "phase", None) or getattr(labeller, "phase", "")]]
                    if getattr(expert, "primitive", None) is not None:  # the Fetch expert names its primitive
                        rows.append(pairs[f"{expert.primitive or '-'} / {getattr(labeller, 'phase', '')}"])
                    for ph in rows:
                        ph["steps"] += 1
                        ph["grip"] += g
                        ph["motion"] += d <= tol
                obs, _, _, truncated, info = env.step(executed)
                if truncated or expert.done:  # on past success, as the demonstrations are recorded
                    break
    finally:
        env.close()
    n = max(len(grip), 1)
    return {"env_id": env_id, "tol": tol, **({"noise": noise} if noise else {}), "steps": len(grip),
            "grip": sum(grip) / n, "motion": sum(motion) / n, "motion_0.1": sum(tight) / n, "unlabelable": dict(unl),
            "phases": {k: dict(v) for k, v in phases.items()},
            **({"by_primitive": {k: dict(v) for k, v in pairs.items()}} if pairs else {})}


@dataclass
class RecoveryEpisode:
    env_id: str
    seed: int
    switch: int  # step at which the labeller took over (after the noisy expert and the random motions)
    success: bool  # the task was solved after the switch
    before_switch: bool  # already solved before the switch (not a recovery; reported apart)
    steps: int  # env steps in all
    held: int  # labeller steps spent holding still on unlabelable states
    failure: str = ""  # "" | "timeout" | "unlabelable:<reason>" | "terminated_unsolved"
    limit: int = 0  # the env's own step limit (0: not recorded); with extra steps, a success may come after it


def recovery(env_id: str, seeds, noise: str = "high", k_range: tuple[int, int] = (5, 50), random_steps: int = 8,
             random_scale: float = 0.5, patience: int = 10, progress: bool = False,
             policy=None, extra_steps: int = 0) -> list[RecoveryEpisode]:
    """Perturb each episode (noisy expert, then random motions), then let the labeller alone finish it.

    ``policy`` (a :class:`~dt_gym.policy.DreamTrajectoryPolicy`): it drives the steps before the switch instead of
    the noisy expert, so the labeller takes over from the states a learned policy reaches (64x64 images).
    ``extra_steps``: run this many steps past the env's own limit (a late perturbation leaves the labeller less
    time than the script had; :func:`recovery_row` counts the successes within the limit apart)."""
    from dt_gym.envs.errors import LabelUnavailable
    from dt_gym.experts import ExpertNoise

    preset = ExpertNoise.preset(noise)
    import gymnasium as gym

    limit = int(gym.spec(env_id).max_episode_steps or 0)
    env = _env(env_id, images=policy is not None, extra_steps=extra_steps)
    out = []
    g_idx = _grip_channel(env)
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
            t, held, waiting, failure, ended, before, last = 0, 0, 0, "timeout", False, False, None
            while not ended:
                if t < switch - random_steps:
                    a = expert.act(obs, info) if policy is None else policy.select_action(obs, instruction=instruction)
                elif t < switch:
                    w = (t - switch + random_steps) / max(random_steps - 1, 1)
                    a = np.clip((1 - w) * a0 + w * a1, -1, 1).astype(np.float32)
                    a[g_idx] = _grip_as_it_is(env, last, g_idx)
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
                        a[g_idx] = _grip_as_it_is(env, last, g_idx)
                obs, _, terminated, truncated, info = env.step(a)
                last = a
                t += 1
                if terminated and not info.get("is_success", True):  # a failure that ends the episode (Fetch: force)
                    failure, ended = "terminated_unsolved", True
                elif terminated and t <= switch:
                    before, ended = True, True
                elif terminated:
                    failure, ended = "", True
                elif truncated:
                    ended = True
            out.append(RecoveryEpisode(env_id, int(seed), switch, failure == "" and not before, before, t, held,
                                       "" if before else failure, limit))
    finally:
        env.close()
    return out


def recovery_row(episodes: list[RecoveryEpisode]) -> dict:
    """Success over the episodes not solved before the switch; ``within_limit``: those solved by the env's own step
    limit (the same as ``successes`` unless the recovery ran with extra steps)."""
    counted = [e for e in episodes if not e.before_switch]
    k = sum(e.success for e in counted)
    k_limit = sum(e.success and (not e.limit or e.steps <= e.limit) for e in counted)
    return {"rate": format_rate(k, len(counted)), "successes": k, "episodes": len(counted),
            "within_limit": k_limit, "rate_within_limit": format_rate(k_limit, len(counted)),
            "solved_before_switch": len(episodes) - len(counted),
            "failures": dict(Counter(e.failure for e in counted if not e.success))}


def report_table(report: dict) -> str:
    """The markdown table of a ``relabel_check.json`` report, recomputed from its data: agreement from the per-phase
    step counts, recovery from every episode."""
    lines = ["| env id | agreement steps | grip sign | motion within tol | motion within 0.1 | unlabelable | "
             "recovery success [Wilson 95%] | within the env's step limit | solved before switch | failures |",
             "|---" * 10 + "|"]
    for ag in report["agreement"]:
        env_id, phases = ag["env_id"], ag["phases"].values()
        n = max(sum(p["steps"] for p in phases), 1)
        grip, motion = sum(p["grip"] for p in phases) / n, sum(p["motion"] for p in phases) / n
        row = recovery_row([RecoveryEpisode(**e) for e in report["recovery"][env_id]["episodes_detail"]])
        lines.append(f"| {env_id} | {ag['steps']} | {100 * grip:.1f}% | {100 * motion:.1f}% | "
                     f"{100 * ag['motion_0.1']:.1f}% | {sum(ag['unlabelable'].values())} | {row['rate']} | "
                     f"{row['rate_within_limit']} | {row['solved_before_switch']} | {row['failures'] or '-'} |")
    return "\n".join(lines)


@dataclass
class RelabelCheckArgs(ExperimentArgs):
    """Flags of ``dt-gym exp relabel-check``."""

    out: str = "runs/relabel_check"  # output directory: cells/, relabel_check.json and .md
    episodes: int = 20  # episodes per task for each check
    seed: int = 300_000  # first seed of the agreement episodes
    recovery_seed: int = 310_000  # first seed of the recoveries
    ids: tuple[str, ...] = DEFAULT_IDS  # env ids with a state-only labeller
    tol: float = 0.3  # motion agreement tolerance (normalized action units)
    noise: str = "high"  # ExpertNoise preset before the switch
    k_min: int = 5  # fewest steps before the switch
    k_max: int = 50  # most steps before the switch
    random_steps: int = 8  # smooth random motions after the noisy expert
    random_scale: float = 0.5  # their scale (normalized action units)
    patience: int = 10  # unlabelable steps in a row that end a recovery as a failure
    policy: str = ""  # a policy checkpoint that drives the steps before the switch instead of the noisy expert
    extra_steps: int = 0  # recovery episodes run this many steps past the env's limit (success within it: apart)
    agreement_noise: str = ""  # agreement on this preset's noisy expert episodes, against its intended actions

    def __post_init__(self):
        super().__post_init__()
        if min(self.recovery_seed, self.k_min, self.k_max, self.random_steps, self.extra_steps) < 0 or \
                self.patience < 1:
            raise ValueError("recovery_seed, k_min, k_max, random_steps and extra_steps must be >= 0 and patience >= 1")
        if self.k_max < max(self.k_min, self.random_steps):
            raise ValueError("k_max must be >= k_min and >= random_steps")
        if self.agreement_noise:
            from dt_gym.experts import ExpertNoise

            if ExpertNoise.preset(self.agreement_noise).waypoint_std:
                raise ValueError(f"agreement_noise needs a preset without waypoint offsets (e.g. 'actuation'): with "
                                 f"them the expert means to reach the wrong place; got {self.agreement_noise!r}")
        if not (self.tol > 0 and self.random_scale >= 0):
            raise ValueError(f"tol must be > 0 and random_scale >= 0, got {self.tol}, {self.random_scale}")


def main(argv: list[str] | None = None) -> int:
    args = parse_experiment_args(RelabelCheckArgs, argv, "dt-gym exp relabel-check", __doc__)
    output = ExperimentOutput(args.out, "relabel_check")
    settings = {k: v for k, v in args.to_dict().items() if k not in ("out", "threads", "ids")}
    store = output.store(settings)  # one cell per env id: its agreement and every recovery episode
    t0, report = time.perf_counter(), {"args": args.to_dict(), "agreement": [], "recovery": {}}
    policy = None
    if args.policy:
        from dt_gym.policy import DreamTrajectoryPolicy

        policy = DreamTrajectoryPolicy.from_pretrained(args.policy)
    def work(env_id):
        ag = agreement(env_id, range(args.seed, args.seed + args.episodes), args.tol, noise=args.agreement_noise)
        seeds = range(args.recovery_seed, args.recovery_seed + args.episodes)
        eps = recovery(env_id, seeds, args.noise, (args.k_min, args.k_max), args.random_steps, args.random_scale,
                       args.patience, progress=True, policy=policy, extra_steps=args.extra_steps)
        return {"agreement": ag, "recovery": {**recovery_row(eps), "episodes_detail": [asdict(e) for e in eps]}}, None

    cells = {env_id: store.run(env_id.replace("/", "_"), lambda e=env_id: work(e)) for env_id in args.ids}
    for env_id in [e for e, c in cells.items() if c is None]:
        # another process on this directory is running it: wait for its cell, so every process's report holds
        # every env id asked for (the last to finish no longer overwrites a full table with a partial one)
        cells[env_id] = store.run_or_wait(env_id.replace("/", "_"), lambda e=env_id: work(e))
    for env_id in args.ids:
        report["agreement"].append(cells[env_id]["agreement"])
        report["recovery"][env_id] = cells[env_id]["recovery"]
    table = report_table(report)
    before = f"policy {args.policy}" if args.policy else f"noise {args.noise}"
    print(f"relabel check, {args.episodes} episodes per task and check, tol {args.tol}, {before} before the switch, "
          f"{time.perf_counter() - t0:.0f} s\n\n{table}")
    output.write(report, table)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="relabel-check"))
