"""Is it vision or the data? A state-only policy on the same demos, as the ceiling of the contact failures.

Issue 26's factor study asks what limits the image policy at contact (PickPlace misses the grasp, OpenDrawer loses
the handle). This experiment trains a :class:`~dt_gym.models.state_policy.StateChunkPolicy` on proprioception +
the privileged object state (``ArxLiftEnv.privileged_state()``: fruit, bowl and handle positions in the base frame),
from the image policy's own demos (the shipped ``reproduce`` seeds and counts: 240 / 120 / 120 clean expert
episodes, recorded past success), and runs it closed loop on the image policy's validation seeds, paired by seed.

Arms:

* ``image_policy`` - the shipped trajectory-guided policy, unrefined (both cameras + proprioception);
* ``state_demos`` - the state policy on the same demos: perfect perception, the same data;
* ``state_dart`` - the state policy on the demos plus noise-injected expert rollouts (DART) whose every state is
  labelled with the clean expert's chunk from that state (``env.unwrapped.make_labeller()``): perfect perception
  and data near the states a policy's errors lead to.

Reading it: if ``state_demos`` also fails at contact, the demos limit the image policy (no recovery in clean
expert paths) and finer views alone will not fix it; if it succeeds, perception does. ``state_dart`` against
``state_demos`` says what data near contact buys when perception is not in the way. Every cell (recorded
windows, a trained model, one arm's episodes on one task) resumes through the cell store.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args

__all__ = ["StateCeilingArgs", "ARMS", "DART_LABELS", "record_windows", "join_windows", "state_input", "state_env",
           "padded_chunk", "run_state_policy", "image_policy_episodes", "tables", "main"]

ARMS = ("image_policy", "state_demos", "state_dart")
DART_LABELS = ("labeller", "intended")  # record_windows' DART labels: a state-only labeller's chunk, or intended
TASK_ENVS = {"pick_place": "dt_gym/ArxLift-PickPlace-v0", "open_drawer": "dt_gym/ArxLift-OpenDrawer-v0",
             "close_drawer": "dt_gym/ArxLift-CloseDrawer-v0"}
SHIPPED_DEMOS = {"pick_place": 240, "open_drawer": 120, "close_drawer": 120}  # reproduce.SCALES arx_lift shipped
DART_SEED = 20_000  # noisy-expert episodes: seeds disjoint from the demos (0+), wm (10000+) and held-out (50000+)


@dataclass
class StateCeilingArgs(ExperimentArgs):
    out: str = "runs/state_ceiling"  # output directory (cells/, models/, state_ceiling.{json,md,png})
    episodes: int = 100  # evaluation episodes per task and arm (seeds seed .. seed + episodes - 1)
    seed: int = 300_000  # first evaluation seed (validation)
    tasks: tuple[str, ...] = ("pick_place", "open_drawer", "close_drawer")  # ARX LIFT tasks
    arms: tuple[str, ...] = ARMS  # image_policy, state_demos, state_dart
    demos: int = 0  # clean demos per task, seeds 0.. (0: the shipped policy's counts, 240 / 120 / 120)
    dart_episodes: int = 0  # noise-injected expert episodes per task for state_dart (0: a quarter of the demos)
    dart_label_every: int = 2  # DART: label every this-many-th visited state (a label costs 16 simulated steps)
    dart_noise: str = "medium"  # ExpertNoise preset of the DART rollouts
    train_steps: int = 20_000  # optimizer steps per state policy
    batch_size: int = 256  # windows per step
    execute: int = 8  # actions run from each chunk before replanning (the image policy's)
    bundle: str = ""  # checkpoint bundle of the image policy (empty: the shipped one)
    max_steps: int = 0  # cut every episode at this many steps (0: the task's limit; CI only)
    position_noise_cm: tuple[float, ...] = ()  # also run each state arm with objects misplaced by this std (cm)

    def __post_init__(self):
        super().__post_init__()
        from dt_gym.experts import ExpertNoise

        for name, allowed in (("tasks", TASK_ENVS), ("arms", ARMS)):
            bad = [v for v in getattr(self, name) if v not in allowed]
            if bad:
                raise ValueError(f"{name}: unknown {bad}; choose from {', '.join(allowed)}")
        for k in ("demos", "dart_episodes", "max_steps"):
            if getattr(self, k) < 0:
                raise ValueError(f"{k} must be >= 0, got {getattr(self, k)}")
        for k in ("train_steps", "batch_size", "dart_label_every"):
            if getattr(self, k) < 1:
                raise ValueError(f"{k} must be >= 1, got {getattr(self, k)}")
        if any(not 0 < v <= 50 for v in self.position_noise_cm):
            raise ValueError(f"position_noise_cm must be in (0, 50] cm, got {list(self.position_noise_cm)}")
        if not 1 <= self.execute <= 16:
            raise ValueError(f"execute must be in [1, 16], got {self.execute}")
        ExpertNoise.preset(self.dart_noise)  # an unknown preset: its own one-line error, before any work

    def demo_count(self, task: str) -> int:
        return self.demos or SHIPPED_DEMOS[task]

    def dart_count(self, task: str) -> int:
        return self.dart_episodes or max(1, self.demo_count(task) // 4)


def state_input(env, obs: dict) -> np.ndarray:
    """``(S + P,)`` float32: the observation's proprioception and the env's privileged object state (ARX:
    25 + 15; any env whose ``privileged_state()`` a wrapper or the env itself defines, e.g. PickCube's 29 + 5)."""
    from dt_gym.env_attrs import env_attr

    privileged = env_attr(env, "privileged_state")
    if privileged is None:
        raise TypeError(f"{type(env.unwrapped).__name__} has no privileged_state() (the object state a state "
                        f"policy reads)")
    return np.concatenate([np.asarray(obs["state"], np.float32), privileged()])


def state_env(env_id: str, max_steps: int):
    """``env_id`` made in state mode (no rendering), cut at ``max_steps`` (0: its own limit)."""
    import gymnasium as gym

    return gym.make(env_id, obs_mode="state", **({"max_episode_steps": max_steps} if max_steps else {}))


def padded_chunk(chunk: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """A window's ``(targets (horizon, A), mask (horizon,))`` from the ``h <= horizon`` actions ``chunk (h, A)``:
    the last action repeated past ``h``, masked out."""
    h = len(chunk)
    return np.concatenate([chunk, np.repeat(chunk[-1:], horizon - h, 0)]), np.arange(horizon) < h


def record_windows(env_id: str, seeds, horizon: int = 16, noise: str = "none", max_steps: int = 0,
                   label_every: int = 1, progress: bool = False, labels: str = "labeller") -> tuple[dict, dict]:
    """Drive the env's expert (``noise``: an ExpertNoise preset) from each seed until its script ends (past
    success) or the episode is truncated, and cut every visited state into a window.

    Clean expert: the window's targets are the next ``horizon`` executed actions (a demo). Noisy expert (DART):
    the clean expert's chunk from that state (simulated and undone), so the label never holds the noise, at every
    ``label_every``-th state (the others get no window); a state the labeller cannot label gets none either and
    is counted. With ``labels="intended"`` (an expert that reports ``intended_action``, a noise without waypoint
    offsets such as ``"actuation"``) the targets are instead the next ``horizon`` actions the expert *meant* along
    the noisy path, at every state: DART in its first form (Laskey et al. 2017), no state-only labeller needed.
    Returns ``(record, arrays)`` (a cell store's work):
    the episodes' outcomes, and ``inputs (N, 40)``, ``targets (N, H, A)``, ``mask (N, H)``, ``episode (N,)`` (the
    seed)."""
    from tqdm.auto import tqdm

    from dt_gym.env_attrs import env_attr
    from dt_gym.envs.errors import LabelUnavailable
    from dt_gym.experiments.relabel import expert_chunk, make_labeller
    from dt_gym.experts import ExpertNoise

    if labels not in DART_LABELS:
        raise ValueError(f"labels: unknown {labels!r}; choose from {', '.join(DART_LABELS)}")
    expert_noise = ExpertNoise.preset(noise)
    intended = labels == "intended" and not expert_noise.is_clean
    if intended and expert_noise.waypoint_std > 0:  # the expert would mean to reach the wrong place
        raise ValueError(f"labels='intended' needs a noise without waypoint offsets (e.g. 'actuation'), got {noise!r}")
    env = state_env(env_id, max_steps)
    inputs, targets, mask, episode = [], [], [], []
    success, skipped = [], {}
    try:
        for seed in tqdm(list(seeds), desc=f"record {env_id.split('/')[-1]} ({noise})", disable=not progress):
            obs, info = env.reset(seed=int(seed))
            expert = env_attr(env, "make_expert")(noise=expert_noise, seed=int(seed))
            labeller = None if expert_noise.is_clean or intended else make_labeller(env)
            rows, acts, chunks = [], [], []
            while True:
                rows.append(state_input(env, obs))
                if labeller is not None and (len(rows) - 1) % label_every:
                    chunks.append(None)  # not one of the labelled states
                elif labeller is not None:
                    try:
                        chunks.append(expert_chunk(env, labeller, horizon)[0])
                    except LabelUnavailable as e:
                        chunks.append(None)
                        skipped[e.reason] = skipped.get(e.reason, 0) + 1
                a = expert.act(obs, info)
                if intended and expert.intended_action is None:
                    raise TypeError(f"labels='intended': the expert of {env_id} reports no intended_action")
                acts.append(np.asarray(expert.intended_action if intended else a, np.float32))
                obs, _, _, truncated, info = env.step(a)
                if truncated or expert.done:
                    break
            success.append(bool(info["is_success"]))
            acts = np.stack(acts)
            for t, row in enumerate(rows):
                chunk = acts[t:t + horizon] if labeller is None else chunks[t]
                if chunk is None:
                    continue
                target, valid = padded_chunk(chunk, horizon)
                inputs.append(row)
                targets.append(target)
                mask.append(valid)
                episode.append(int(seed))
    finally:
        env.close()
    arrays = {"inputs": np.stack(inputs), "targets": np.stack(targets).astype(np.float32),
              "mask": np.stack(mask), "episode": np.asarray(episode, np.int64)}
    return {"kind": "data", "env_id": env_id, "noise": noise, **({"labels": "intended"} if intended else {}),
            "episodes": len(success),
            "expert_successes": sum(success), "windows": len(inputs), "skipped_states": skipped}, arrays


def position_offsets(seed: int, std_m: float, task_onehot: np.ndarray) -> np.ndarray:
    """``(15,)`` offsets for :meth:`ArxLiftEnv.privileged_state`: one Gaussian draw (``std_m`` per axis) per object
    of the episode's task (fruit and bowl, or the handle), the same at every step of the episode, as a perception
    error that misplaces an object would be; zero for absent objects, the one-hot, the normal and the opening."""
    out = np.zeros(15, np.float32)
    if std_m > 0:
        draw = np.random.default_rng([int(seed), 7]).normal(0.0, std_m, 9)
        span = slice(3, 9) if task_onehot[0] else slice(9, 12)
        out[span] = draw[: span.stop - span.start]
    return out


def run_state_policy(model, env_id: str, seeds, execute: int = 8, max_steps: int = 0, position_noise: float = 0.0,
                     progress: bool = False) -> list[dict]:
    """Closed-loop episodes of a state policy: a chunk from each ``execute``-th state, its first ``execute``
    actions run. ``position_noise`` (m): the policy sees every object misplaced by :func:`position_offsets`.
    Per episode ``{seed, success, steps, failure}`` (failure modes as ``dt-gym eval`` names them)."""
    from tqdm.auto import tqdm

    from dt_gym.evaluation.failures import EpisodeTrace, classify_failure

    env = state_env(env_id, max_steps)
    out = []
    try:
        for seed in tqdm(list(seeds), desc=f"state policy {env_id.split('/')[-1]}", disable=not progress):
            obs, info = env.reset(seed=int(seed))
            trace, queue, done = EpisodeTrace(), [], False
            offset = np.zeros_like(state_input(env, obs))
            if position_noise > 0:  # ARX's privileged layout (position_offsets)
                offset[25:] = position_offsets(seed, position_noise, env.unwrapped.privileged_state()[:3])
            while not done:
                if not queue:
                    queue = list(model.predict_chunk(state_input(env, obs) + offset)[0, :execute].numpy())
                obs, _, terminated, truncated, info = env.step(queue.pop(0))
                trace.update(info)
                done = terminated or truncated
            ok = bool(info["is_success"])
            out.append({"seed": int(seed), "success": ok, "steps": trace.steps, "failure": classify_failure(trace, ok)})
    finally:
        env.close()
    return out


def image_policy_episodes(bundle: str, env_id: str, seeds, max_steps: int) -> list[dict]:
    """The bundle's trajectory-guided policy, unrefined, through ``dt-gym eval``'s runner: per episode ``{seed,
    success, steps, failure}``."""
    from dt_gym.bundle import resolve_bundle
    from dt_gym.evaluation.closed_loop import evaluate_variant
    from dt_gym.policy import DreamTrajectoryPolicy

    policy = DreamTrajectoryPolicy.from_bundle(resolve_bundle(bundle or None), "traj")
    kwargs = {"image_size": policy.config.image_size[0], **({"max_episode_steps": max_steps} if max_steps else {})}
    r = evaluate_variant(policy, env_id, len(seeds), seeds=list(seeds), env_kwargs=kwargs)
    return [{"seed": e["seed"], "success": bool(e["success"]), "steps": e["steps"], "failure": e["failure"]}
            for e in r.to_dict()["per_episode"]]


def tables(cells: list[dict]) -> tuple[str, dict]:
    """Markdown and JSON summary from the evaluation cells (``{arm, task, per_episode[, position_noise_cm]}``):
    per task, each arm's success [Wilson 95%], its paired difference to the image policy on the same seeds
    (+wins / -losses, exact McNemar p) and its failure modes; rows with misplaced objects follow their arm."""
    from dt_gym.evaluation.failures import format_failures
    from dt_gym.evaluation.stats import cell_summary, format_rate

    evals = {(c["task"], c["arm"], float(c.get("position_noise_cm", 0))): c for c in cells if c.get("kind") == "eval"}
    rows = ["| task | arm | objects misplaced (cm, std) | success [Wilson 95%] (k/n) | vs image policy: +wins / "
            "-losses | McNemar p | failures |", "|---|---|---|---|---|---|---|"]
    summary = []
    for task in TASK_ENVS:
        base = evals.get((task, "image_policy", 0.0))
        for arm in ARMS:
            for (t, a, cm), c in sorted(evals.items(), key=lambda kv: kv[0][2]):
                if (t, a) != (task, arm):
                    continue
                entry = {"task": task, "arm": arm, "position_noise_cm": cm, **cell_summary(c, base)}
                vs, p = "-", "-"
                if "mcnemar_p" in entry:
                    vs, p = f"+{entry['wins']} / -{entry['losses']}", f"{entry['mcnemar_p']:.3g}"
                summary.append(entry)
                rows.append(f"| {task} | {arm} | {cm:g} | {format_rate(entry['successes'], entry['n'])} | {vs} | {p} | "
                            f"{format_failures(entry['failures'])} |")
    return "\n".join(rows), {"arms": summary}


def _figure(summary: dict):
    def draw(path: Path) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        clean = [e for e in summary["arms"] if e["position_noise_cm"] == 0]
        tasks = [t for t in TASK_ENVS if any(e["task"] == t for e in clean)]
        noisy = any(e["position_noise_cm"] > 0 for e in summary["arms"])
        fig, axes = plt.subplots(1, 2 if noisy else 1, figsize=(11 if noisy else 7, 3.6), squeeze=False)
        ax = axes[0, 0]
        width = 0.8 / len(ARMS)
        for j, arm in enumerate(ARMS):
            pts = [(i, e) for i, t in enumerate(tasks) for e in clean if e["task"] == t and e["arm"] == arm]
            if not pts:
                continue
            xs = [i + (j - (len(ARMS) - 1) / 2) * width for i, _ in pts]
            rate = [100 * e["successes"] / e["n"] for _, e in pts]
            err = [[r - 100 * e["wilson95"][0] for r, (_, e) in zip(rate, pts)],
                   [100 * e["wilson95"][1] - r for r, (_, e) in zip(rate, pts)]]
            ax.bar(xs, rate, width, yerr=err, capsize=3, label=arm)
        ax.set_xticks(range(len(tasks)), tasks)
        ax.set_ylabel("success % [Wilson 95%]")
        ax.set_ylim(0, 105)
        ax.legend(fontsize=8)
        ax.set_title("image policy vs state-only policies (same demos)", fontsize=9)
        if noisy:
            ax = axes[0, 1]
            for task in tasks:
                for arm in ARMS[1:]:
                    pts = sorted((e["position_noise_cm"], e) for e in summary["arms"]
                                 if e["task"] == task and e["arm"] == arm)
                    if len(pts) > 1:
                        ax.errorbar([cm for cm, _ in pts], [100 * e["successes"] / e["n"] for _, e in pts],
                                    yerr=[[100 * (e["successes"] / e["n"] - e["wilson95"][0]) for _, e in pts],
                                          [100 * (e["wilson95"][1] - e["successes"] / e["n"]) for _, e in pts]],
                                    marker="o", capsize=3, label=f"{task} ({arm})")
            ax.set_xlabel("objects misplaced by (cm, std per axis, fixed per episode)")
            ax.set_ylabel("success %")
            ax.set_ylim(0, 105)
            ax.legend(fontsize=7)
            ax.set_title("how exact perception must be", fontsize=9)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)

    return draw


def join_windows(parts: list[dict]) -> dict:
    """One training set from window sets of :func:`record_windows`' layout (demos, DART, DAgger rounds...): their
    arrays concatenated, each part's ``episode`` ids offset by ``1_000_000 x`` its index, since a window's episode
    is its seed within one part and the validation split must see distinct episodes."""
    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    data["episode"] = np.concatenate([p["episode"] + 1_000_000 * i for i, p in enumerate(parts)])
    return data


def _trained(store, arm: str, parts: list[dict], model_dir: Path, args: StateCeilingArgs):
    """The arm's state policy: trained on the windows ``parts`` (one cell), or loaded when that cell is done."""
    from dt_gym.models.state_policy import StateChunkPolicy, StatePolicyConfig
    from dt_gym.training.state_policy import fit_state_policy

    def train():
        data = join_windows(parts)
        cfg = StatePolicyConfig(input_dim=data["inputs"].shape[1], horizon=data["targets"].shape[1])
        model, history = fit_state_policy(data["inputs"], data["targets"], data["mask"], data["episode"], cfg,
                                          steps=args.train_steps, batch_size=args.batch_size)
        model.save_pretrained(model_dir)
        return {"kind": "model", "arm": arm, "windows": int(len(data["inputs"])), "history": history}, None

    store.run(f"model_{arm}", train)
    return StateChunkPolicy.from_pretrained(model_dir)


def main(argv=None) -> int:
    args = parse_experiment_args(StateCeilingArgs, argv, prog="dt-gym exp state-ceiling", description=__doc__)
    output = ExperimentOutput(args.out, "state_ceiling")
    settings = {k: v for k, v in args.to_dict().items() if k not in ("out", "threads")}
    # cells are per arm and task: a run of some arms or tasks (two processes, one per core) shares the store
    store = output.store(settings, volatile=("arms", "tasks", "position_noise_cm"))
    seeds = list(range(args.seed, args.seed + args.episodes))

    def windows(task: str, source: str) -> dict:
        n = args.demo_count(task) if source == "demos" else args.dart_count(task)
        first, noise = (0, "none") if source == "demos" else (DART_SEED, args.dart_noise)
        key = f"data_{source}_{task}"
        store.run(key, lambda: record_windows(TASK_ENVS[task], range(first, first + n), noise=noise,
                                              max_steps=args.max_steps, label_every=args.dart_label_every,
                                              progress=True))
        return store.arrays(key)

    for arm in args.arms:
        model = None
        if arm != "image_policy":
            parts = [windows(t, "demos") for t in TASK_ENVS]  # one policy for the three tasks, as the image one
            if arm == "state_dart":
                parts += [windows(t, "dart") for t in TASK_ENVS]
            model = _trained(store, arm, parts, Path(args.out) / "models" / arm, args)
        for task in args.tasks:
            def evaluate(arm=arm, task=task, model=model):
                if model is None:
                    eps = image_policy_episodes(args.bundle, TASK_ENVS[task], seeds, args.max_steps)
                else:
                    eps = run_state_policy(model, TASK_ENVS[task], seeds, args.execute, args.max_steps,
                                           progress=True)
                return {"kind": "eval", "arm": arm, "task": task, "per_episode": eps}, None

            store.run(f"eval_{arm}_{task}", evaluate)
            for cm in (args.position_noise_cm if model is not None else ()):
                def noisy(arm=arm, task=task, model=model, cm=cm):
                    eps = run_state_policy(model, TASK_ENVS[task], seeds, args.execute, args.max_steps,
                                           position_noise=cm / 100, progress=True)
                    return {"kind": "eval", "arm": arm, "task": task, "position_noise_cm": cm, "per_episode": eps}, None

                store.run(f"eval_{arm}_{task}_noise{cm:g}cm", noisy)
    records = store.records()
    markdown, summary = tables(records)
    data_cells = [{k: r[k] for k in ("env_id", "noise", "episodes", "expert_successes", "windows",
                                     "skipped_states")} for r in records if r.get("kind") == "data"]
    output.write({"settings": settings, "summary": summary, "data": data_cells,
                  "models": [{k: r[k] for k in ("arm", "windows", "history")} for r in records
                             if r.get("kind") == "model"],
                  "cells": [r for r in records if r.get("kind") == "eval"]},
                 markdown=markdown, figure=_figure(summary))
    print(markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
