"""DAgger for a state policy: roll it out, label the states it visits with the expert's chunk, train on the union.

Demos show clean expert paths and DART shows the states the expert's own noise leads to; neither shows where the
*policy's* errors lead (a finger 4 cm above the bar, a drawer stopped half way). :func:`policy_windows` rolls a
:class:`~dt_gym.models.state_policy.StateChunkPolicy` out closed loop, as
:func:`~dt_gym.experiments.state_ceiling.run_state_policy` does (a chunk every ``execute`` steps, the true
privileged state), and cuts every ``label_every``-th visited state into a training window whose targets are the
clean expert's next ``horizon`` actions from that state (the env's state-only labeller, simulated and undone:
:func:`~dt_gym.experiments.relabel.expert_chunk`; 16 simulated steps per label). ``labels="path"`` is the cheap form
(one labeller call per step, no look-ahead): every visited state is labelled with the expert's action there, and a
window's targets are those labels at the next ``horizon`` states of the path the policy took, as DART's "intended"
labels are along the noisy expert's path; a refused state ends the windows that would reach it. ``labels="step"``
keeps only the first of those (the expert's action at the visited state itself, the rest of the chunk masked): the
one label along a policy's path that does not depend on what the policy did next. With ``beta > 0``
each chunk is the expert's with that probability (the first rounds of DAgger's beta schedule), drawn from a
per-episode stream that does not depend on the labels; ``beta = 0`` is the pure policy. A state the labeller
refuses gets no window and is counted by reason.

The windows have :func:`~dt_gym.experiments.state_ceiling.record_windows`' layout, so a round's training set is the
demos + DART windows plus those of every earlier round (``dt-gym exp pixel-modular --control-rounds R``). Their
record says where they came from (``"source": "dagger"``, the round's ``beta``, the policy's own successes).

``dt-gym exp state-dagger`` runs the loop for one ARX task's state policy (the shipped modular checkpoint's by
default)::

    dt-gym exp state-dagger --task close_drawer --rounds 1 --dagger-episodes 400 --out runs/state_dagger_close

Round ``r`` rolls out round ``r - 1``'s policy (round 0: ``--init``) on seeds ``DAGGER_SEED + ...``, labels what
it visits, and trains a policy from scratch on the clean demos of ``--demo-tasks`` plus every round's windows so
far; every round's policy then runs with the true object state on the evaluation seeds (validation by default),
paired by seed against round 0. Each stage is a cell (resumable); ``models/round_<r>/`` holds round ``r``'s
policy, which ``dt-gym exp modular-eval --task-state-policy TASK=DIR`` puts behind the camera estimator.

Read the label gap (:func:`first_action_gap`) before trusting a round: on ARX CloseDrawer the labels sat 0.154
from the shipped policy's first action where its demos sit 0.020, and every round we ran made it worse (docs/
results.md, "DAgger for CloseDrawer's state policy").
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args

__all__ = ["policy_windows", "LABELS", "StateDaggerArgs", "DAGGER_SEED", "main"]


LABELS = ("chunk", "path", "step")
# rollouts of the state policy's rounds: disjoint from the demos (0+), DART (20000+), the image policy's DAgger
# (200000 + a few hundred), validation (300000+), labels (400000+) and every held-out range (100000..109999)
DAGGER_SEED = 250_000


def policy_windows(model, env_id: str, seeds, horizon: int = 16, execute: int = 8, label_every: int = 4,
                   beta: float = 0.0, max_steps: int = 0, progress: bool = False, labels: str = "chunk",
                   only_failures: bool = False) -> tuple[dict, dict]:
    """Roll ``model`` out from each seed and label what it visits (module docstring).

    ``only_failures``: first roll each seed out unlabelled and label (roll out again, the same actions from the
    same start) only the episodes the policy fails: windows where the policy needs a correction, none along the
    paths it already solves (needs ``beta = 0``). Their count is ``labelled_episodes`` in the record. A look-ahead
    and its restore can leave the physics ~1e-6 off (seen on ARX CloseDrawer), which grows over an episode, so a
    labelled pass may part from its unlabelled one and even succeed: ``policy_successes`` counts the labelled
    passes' own outcomes.

    Returns ``(record, arrays)`` (a cell store's work): ``record`` ``{kind, source, labels, env_id, beta, episodes,
    policy_successes, expert_chunks, windows, skipped_states}``; ``arrays`` ``inputs (N, D)``, ``targets (N, H,
    A)``, ``mask (N, H)``, ``episode (N,)`` (the seed)."""
    from tqdm.auto import tqdm

    from dt_gym.envs.errors import LabelUnavailable
    from dt_gym.experiments.relabel import expert_chunk, make_labeller
    from dt_gym.experiments.state_ceiling import padded_chunk, run_state_policy, state_env, state_input

    if label_every < 1 or not 1 <= execute <= horizon:
        raise ValueError(f"policy_windows: label_every must be >= 1 and execute in [1, {horizon}], got "
                         f"{label_every}, {execute}")
    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"policy_windows: beta must be in [0, 1], got {beta}")
    if labels not in LABELS:
        raise ValueError(f"policy_windows: labels must be one of {LABELS}, got {labels!r}")
    if only_failures and beta > 0:
        raise ValueError("policy_windows: only_failures needs beta = 0 (the unlabelled pass must be the path "
                         "the labelled one takes)")
    seeds, solved = [int(s) for s in seeds], set()
    if only_failures:  # the unlabelled pass, as the policy's own evaluation runs it
        solved = {e["seed"] for e in run_state_policy(model, env_id, seeds, execute, max_steps) if e["success"]}
    env = state_env(env_id, max_steps)
    inputs, targets, mask, episode = [], [], [], []
    successes, skipped, expert_chunks, labelled = [], {}, 0, 0

    def window(row: np.ndarray, chunk: np.ndarray, seed: int) -> None:
        target, valid = padded_chunk(chunk, horizon)
        inputs.append(row), targets.append(target), mask.append(valid), episode.append(seed)

    try:
        for seed in tqdm(seeds, desc=f"dagger {env_id.split('/')[-1]} (beta {beta:g})", disable=not progress):
            if seed in solved:
                successes.append(True)
                continue
            labelled += 1
            obs, info = env.reset(seed=int(seed))
            labeller = make_labeller(env)  # made after the reset: it may read the episode's layout
            rng = np.random.default_rng([int(seed), 11])
            queue, t, done, rows, steps = [], 0, False, [], []
            while not done:
                row = state_input(env, obs)
                chunk = None
                if labels in ("path", "step"):
                    rows.append(row)
                    try:
                        steps.append(labeller.label())
                    except LabelUnavailable as e:
                        steps.append(None)
                        skipped[e.reason] = skipped.get(e.reason, 0) + 1
                elif t % label_every == 0:
                    try:
                        chunk = expert_chunk(env, labeller, horizon)[0]
                    except LabelUnavailable as e:
                        skipped[e.reason] = skipped.get(e.reason, 0) + 1
                if chunk is not None:
                    window(row, chunk, int(seed))
                if not queue:
                    expert_turn = rng.random() < beta  # drawn at every replan, label or not
                    if expert_turn and chunk is None:
                        try:
                            chunk = expert_chunk(env, labeller, horizon)[0]
                        except LabelUnavailable:
                            expert_turn = False
                    expert_turn = expert_turn and len(chunk) >= execute
                    expert_chunks += expert_turn
                    run = chunk if expert_turn else model.predict_chunk(row)[0].numpy()
                    queue = list(np.asarray(run[:execute], np.float32))
                obs, _, terminated, truncated, info = env.step(queue.pop(0))
                t += 1
                done = terminated or truncated
            successes.append(bool(info["is_success"]))
            for i in range(0, len(rows), label_every):  # path labels: the next horizon labels along the path
                run = []
                for a in steps[i:i + (horizon if labels == "path" else 1)]:
                    if a is None:
                        break
                    run.append(a)
                if run:
                    window(rows[i], np.stack(run), int(seed))
    finally:
        env.close()
    if not inputs and only_failures and not labelled:
        raise RuntimeError(f"policy_windows: the policy solved all {len(successes)} rollouts of {env_id}, so "
                           f"only_failures has nothing to label; roll out more episodes")
    if not inputs:
        raise RuntimeError(f"policy_windows: no state of {env_id}'s rollouts could be labelled ({skipped})")
    arrays = {"inputs": np.stack(inputs), "targets": np.stack(targets).astype(np.float32),
              "mask": np.stack(mask), "episode": np.asarray(episode, np.int64)}
    return {"kind": "data", "source": "dagger", "labels": labels, "env_id": env_id, "beta": float(beta),
            "episodes": len(successes),
            "policy_successes": int(sum(successes)), "expert_chunks": int(expert_chunks), "windows": len(inputs),
            "skipped_states": skipped, **({"labelled_episodes": labelled} if only_failures else {})}, arrays


@dataclass
class StateDaggerArgs(ExperimentArgs):
    """Flags of ``dt-gym exp state-dagger`` (module docstring)."""

    out: str = "runs/state_dagger"  # output directory (cells/, models/round_<r>/, state_dagger.{json,md})
    task: str = "close_drawer"  # ARX LIFT task whose state policy the rounds train (pick_place, open_drawer, ...)
    init: str = ""  # round 0's state policy directory ("": the shipped modular checkpoint's policy for the task)
    demo_tasks: tuple[str, ...] = ("task",)  # whose clean demos every round trains on ("task": --task's only)
    demos: int = 0  # clean demos per demo task, seeds 0.. (0: the shipped policy's counts, 240 / 120 / 120)
    rounds: int = 1  # DAgger rounds after round 0
    dagger_episodes: int = 400  # rollouts per round (seeds DAGGER_SEED + (r - 1) * dagger_episodes ..)
    label_every: int = 2  # label every this-many-th visited state (a chunk label costs 16 simulated steps)
    beta: float = 0.0  # probability that a chunk is the expert's (0: the pure policy)
    labels: str = "chunk"  # chunk, path or step (policy_windows)
    only_failures: bool = False  # label only the rollouts the policy fails (none of the paths it solves)
    train_steps: int = 20_000  # optimizer steps per round's policy (trained from scratch)
    batch_size: int = 256  # windows per step
    execute: int = 8  # actions run from each chunk before replanning
    episodes: int = 1000  # evaluation episodes per round (seeds seed .. seed + episodes - 1)
    seed: int = 300_100  # first evaluation seed (validation)
    max_steps: int = 0  # cut every episode at this many steps (0: the task's limit; CI only)

    def __post_init__(self):
        from dt_gym.experiments.state_ceiling import TASK_ENVS

        super().__post_init__()
        known = set(TASK_ENVS)
        if self.task not in known:
            raise ValueError(f"task: unknown {self.task!r}; choose from {', '.join(sorted(known))}")
        bad = [t for t in self.demo_tasks if t not in known | {"task"}]
        if bad:
            raise ValueError(f"demo_tasks: unknown {bad}; choose from task, {', '.join(sorted(known))}")
        if self.labels not in LABELS:
            raise ValueError(f"labels: unknown {self.labels!r}; choose from {', '.join(LABELS)}")
        for name in ("rounds", "demos", "dagger_episodes", "label_every", "train_steps", "batch_size", "execute"):
            least = 0 if name in ("rounds", "demos") else 1
            if getattr(self, name) < least:
                raise ValueError(f"{name} must be >= {least}, got {getattr(self, name)}")
        if not 0.0 <= self.beta <= 1.0:
            raise ValueError(f"beta must be in [0, 1], got {self.beta}")
        if self.only_failures and self.beta > 0:
            raise ValueError("only_failures needs beta 0 (the unlabelled pass must take the labelled one's path)")
        if self.init and not (Path(self.init) / "config.json").is_file():
            raise ValueError(f"init: {self.init} holds no state policy (no config.json)")

    @property
    def demo_task_names(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(self.task if t == "task" else t for t in self.demo_tasks))


def table(evals: list[dict]) -> tuple[str, list[dict]]:
    """Markdown and rows of the rounds' evaluations (``{round, per_episode}``), each paired by seed with round 0."""
    from collections import Counter

    from dt_gym.evaluation.stats import format_rate, mcnemar_exact, paired_by_seed, paired_counts, wilson_interval

    evals = sorted(evals, key=lambda c: c["round"])
    base = evals[0]
    lines = ["| round | training windows | success [Wilson 95%] (k/n) | vs round 0: +wins / -losses | McNemar p | "
             "failures |", "|---|---|---|---|---|---|"]
    rows = []
    for c in evals:
        eps = c["per_episode"]
        k, n = sum(e["success"] for e in eps), len(eps)
        fails = Counter(e["failure"] or "?" for e in eps if not e["success"])
        row = {"round": c["round"], "successes": k, "n": n, "wilson95": wilson_interval(k, n),
               "windows": c.get("windows"), "failures": dict(fails)}
        vs = "- | -"
        if c is not base:
            a, b = paired_by_seed(c, base)
            row["wins"], row["losses"] = paired_counts(a, b)
            row["mcnemar_p"] = mcnemar_exact(a, b)
            vs = f"+{row['wins']} / -{row['losses']} | {row['mcnemar_p']:.3g}"
        rows.append(row)
        fail = ", ".join(f"{m} {v}" for m, v in fails.most_common()) or "-"
        lines.append(f"| {c['round']} | {c.get('windows') or '-'} | {format_rate(k, n)} | {vs} | {fail} |")
    return "\n".join(lines), rows


def first_action_gap(policy, windows: dict, n: int = 4000) -> float:
    """Mean ``|label - policy|`` of the first action of up to ``n`` windows (a fixed subsample), averaged over
    the action dims, in the policy's normalized action units: how far ``windows``' targets sit from what ``policy``
    does at their states."""
    import torch

    idx = np.random.default_rng(0).permutation(len(windows["inputs"]))[:n]
    with torch.no_grad():
        pred = policy.predict_chunk(windows["inputs"][idx]).numpy()[:, 0]
    return float(np.abs(pred - windows["targets"][idx, 0]).mean())


def gap_table(rounds: list[dict]) -> str:
    """Markdown of each round's rollouts and how far their labels sit from the rolled-out policy (first_action_gap)."""
    lines = ["| round | rollouts (policy successes) | labelled windows | first-action gap, labels vs the rolled-out "
             "policy | the same on its demos |", "|---|---|---|---|---|"]
    for r in rounds:
        lines.append(f"| {r['round']} | {r['episodes']} ({r['policy_successes']}) | {r['windows']} | "
                     f"{r['label_gap']:.3f} | {r['demo_gap']:.3f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    from dt_gym.experiments.state_ceiling import (
        SHIPPED_DEMOS,
        TASK_ENVS,
        join_windows,
        record_windows,
        run_state_policy,
    )
    from dt_gym.models.object_estimator import file_sha256
    from dt_gym.models.state_policy import StateChunkPolicy, StatePolicyConfig
    from dt_gym.training.state_policy import fit_state_policy

    args = parse_experiment_args(StateDaggerArgs, argv, prog="dt-gym exp state-dagger", description=__doc__)
    env_id = TASK_ENVS[args.task]
    init = Path(args.init) if args.init else _shipped_state_policy(args.task)
    output = ExperimentOutput(args.out, "state_dagger")
    settings = {k: v for k, v in args.to_dict().items() if k not in ("out", "threads", "rounds", "episodes", "seed")}
    settings["init_sha256"] = file_sha256(init / "model.safetensors")
    if not settings["only_failures"]:  # the default: the settings of stores from before the option
        del settings["only_failures"]
    store = output.store(settings)  # a store serves more rounds or other evaluation seeds of the same recipe
    models = Path(args.out) / "models"
    parts = []
    for t in args.demo_task_names:
        store.run(f"data_demos_{t}", lambda t=t: record_windows(TASK_ENVS[t], range(args.demos or SHIPPED_DEMOS[t]),
                                                               max_steps=args.max_steps, progress=True))
        parts.append(store.arrays(f"data_demos_{t}"))
    names = args.demo_task_names  # the gap's reference: the task's own demos (else every demo task's)
    task_demos = parts[names.index(args.task)] if args.task in names else join_windows(parts)

    def train(r: int, used: list[dict]):
        data = join_windows(used)
        cfg = StatePolicyConfig(input_dim=data["inputs"].shape[1], horizon=data["targets"].shape[1],
                                embodiment=policy.config.embodiment)
        model, history = fit_state_policy(data["inputs"], data["targets"], data["mask"], data["episode"], cfg,
                                          steps=args.train_steps, batch_size=args.batch_size,
                                          embodiment=policy.embodiment)  # every round: the init's robot
        model.save_pretrained(models / f"round_{r}")
        return {"kind": "model", "round": r, "windows": int(len(data["inputs"])), "history": history}, None

    policy = StateChunkPolicy.from_pretrained(init)
    seeds = list(range(args.seed, args.seed + args.episodes))
    span = f"{seeds[0]}-{seeds[-1]}"
    evals, rounds = [], []
    for r in range(args.rounds + 1):
        if r:  # roll out the previous round's policy, label what it visits, retrain on everything so far
            start = DAGGER_SEED + (r - 1) * args.dagger_episodes
            store.run(f"data_dagger_r{r}", lambda start=start, model=policy: policy_windows(
                model, env_id, range(start, start + args.dagger_episodes), execute=args.execute,
                label_every=args.label_every, beta=args.beta, max_steps=args.max_steps, progress=True,
                labels=args.labels, only_failures=args.only_failures))
            parts.append(store.arrays(f"data_dagger_r{r}"))
            # how far the labels sit from what the rolled-out policy does there, against the same on the demos it
            # learned from: a labeller that agrees with the demos' teacher adds little gap on near-demo states
            rounds.append({**store.get(f"data_dagger_r{r}"), "round": r,
                           "label_gap": first_action_gap(policy, parts[-1]),
                           "demo_gap": first_action_gap(policy, task_demos)})
            store.run(f"model_r{r}", lambda r=r, used=list(parts): train(r, used))
            policy = StateChunkPolicy.from_pretrained(models / f"round_{r}")
        store.run(f"eval_r{r}_{span}", lambda r=r, model=policy: (
            {"kind": "eval", "round": r, "env_id": env_id,
             "per_episode": run_state_policy(model, env_id, seeds, args.execute, args.max_steps, progress=True)},
            None))
        windows = store.get(f"model_r{r}")["windows"] if r else None
        evals.append({**store.get(f"eval_r{r}_{span}"), "windows": windows})
    markdown, rows = table(evals)
    if rounds:
        markdown += "\n\n" + gap_table(rounds)
    output.write({"settings": {**settings, "rounds": args.rounds, "episodes": args.episodes, "seed": args.seed},
                  "init": _shown(init), "rows": rows, "rounds": rounds,
                  "models": [{k: v for k, v in store.get(f"model_r{r}").items() if k != "kind"}
                             for r in range(1, args.rounds + 1)],
                  "cells": evals}, markdown=markdown)
    print(markdown)
    return 0


def _shipped_state_policy(task: str) -> Path:
    """The shipped modular checkpoint's state policy for ``task`` (its own, or the shared one)."""
    from dt_gym.assets import shipped_bundle
    from dt_gym.modular_policy import SHIPPED_MODULAR

    root = Path(shipped_bundle(SHIPPED_MODULAR))
    own = root / f"state_policy_{task}"
    return own if own.is_dir() else root / "state_policy"


def _shown(path: Path) -> str:
    """``path`` relative to the working directory when inside it (a committed result names no machine's paths)."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


if __name__ == "__main__":
    from dt_gym.experiments.registry import run_experiment_main

    raise SystemExit(run_experiment_main(main, name="state-dagger"))
