"""Closed-loop success of a ModularCameraPolicy checkpoint against the image policy, paired by seed.

``dt-gym exp modular-policy`` fits and tries one estimator on validation seeds; this experiment evaluates a whole
:class:`~dt_gym.modular_policy.ModularCameraPolicy` checkpoint (default: the shipped one,
``dt_gym/assets/checkpoints/modular``) on every task it has an estimator for, beside the shipped image policy
unrefined, in one harness on the same seeds: the form a pre-registered held-out check takes
(``docs/preregistration/``). Arms:

* ``modular`` - the checkpoint through the policy object (:func:`~dt_gym.experiments.modular_policy.run_modular`:
  cameras -> frozen encoder -> estimator -> state policy; nothing privileged at run time);
* ``image_policy`` - the bundle's trajectory-guided policy, unrefined (``dt-gym eval --variants traj``).

Cells per (arm, task); each records the checkpoint's digests, so cells of another checkpoint never mix.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args

__all__ = ["ModularEvalArgs", "ARMS", "checkpoint_digests", "tables", "main"]

ARMS = ("image_policy", "modular")


@dataclass
class ModularEvalArgs(ExperimentArgs):
    out: str = "runs/modular_eval"  # output directory
    episodes: int = 100  # episodes per arm and task (seeds seed .. seed + episodes - 1)
    seed: int = 300_000  # first seed (validation 300000+; held-out only in a pre-registered run)
    checkpoint: str = ""  # ModularCameraPolicy directory (empty: the shipped dt_gym/assets/checkpoints/modular)
    bundle: str = ""  # checkpoint bundle: the image policy arm and the modular policy's encoder (empty: shipped)
    tasks: tuple[str, ...] = ("pick_place", "open_drawer", "close_drawer")  # ARX LIFT tasks
    arms: tuple[str, ...] = ARMS  # image_policy, modular
    max_steps: int = 0  # cut every episode at this many steps (0: the task's limit; CI only)

    def __post_init__(self):
        super().__post_init__()
        from dt_gym.experiments.modular_policy import TASK_ENVS

        bad = [t for t in self.tasks if t not in TASK_ENVS] + [a for a in self.arms if a not in ARMS]
        if bad:
            raise ValueError(f"unknown tasks or arms {bad}; tasks: {', '.join(TASK_ENVS)}; arms: {', '.join(ARMS)}")
        if self.max_steps < 0:
            raise ValueError(f"max_steps must be >= 0, got {self.max_steps}")
        if self.checkpoint and not (Path(self.checkpoint) / "modular.json").is_file():
            raise ValueError(f"checkpoint: no modular.json in {self.checkpoint} (a ModularCameraPolicy directory)")


def checkpoint_digests(directory: str | Path) -> dict[str, str]:
    """``{relative path: sha256}`` of every weights file of a ModularCameraPolicy directory, plus its modular.json."""
    from dt_gym.models.object_estimator import file_sha256

    d = Path(directory)
    files = sorted([d / "modular.json", *d.glob("*/model.safetensors")])
    return {str(f.relative_to(d)): file_sha256(f) for f in files}


def tables(cells: list[dict]) -> tuple[str, dict]:
    """Markdown and JSON summary: per task, each arm's success [Wilson 95%] (k/n), the modular arm's paired
    difference to the image policy on the same seeds (+wins / -losses, exact McNemar p, and p after Holm over the
    tasks in the table), failure modes."""
    from dt_gym.evaluation.failures import format_failures
    from dt_gym.evaluation.stats import cell_summary, format_rate
    from dt_gym.experiments.modular_policy import TASK_ENVS
    from dt_gym.experiments.preregistered import holm

    evals = {(c["task"], c["arm"]): c for c in cells if c.get("kind") == "eval"}
    summary = []
    for task in TASK_ENVS:
        base = evals.get((task, "image_policy"))
        for arm in ARMS:
            c = evals.get((task, arm))
            if c is None:
                continue
            summary.append({"task": task, "arm": arm, **cell_summary(c, base)})
    adjusted = holm({e["task"]: e["mcnemar_p"] for e in summary if "mcnemar_p" in e})
    rows = ["| task | arm | success [Wilson 95%] (k/n) | vs image policy: +wins / -losses | McNemar p | p (Holm) | "
            "failures |", "|---|---|---|---|---|---|---|"]
    for e in summary:
        vs, p, ph = "-", "-", "-"
        if "mcnemar_p" in e:
            e["holm_p"] = adjusted[e["task"]]
            vs, p, ph = f"+{e['wins']} / -{e['losses']}", f"{e['mcnemar_p']:.3g}", f"{e['holm_p']:.3g}"
        rows.append(f"| {e['task']} | {e['arm']} | {format_rate(e['successes'], e['n'])} | {vs} | {p} | {ph} | "
                    f"{format_failures(e['failures'])} |")
    return "\n".join(rows), {"arms": summary}


def main(argv=None) -> int:
    args = parse_experiment_args(ModularEvalArgs, argv, prog="dt-gym exp modular-eval", description=__doc__)
    from dt_gym.bundle import resolve_bundle
    from dt_gym.experiments.modular_policy import TASK_ENVS, run_modular
    from dt_gym.experiments.state_ceiling import image_policy_episodes
    from dt_gym.modular_policy import SHIPPED_MODULAR, ModularCameraPolicy

    if args.checkpoint:
        directory = Path(args.checkpoint)
    else:
        from dt_gym.assets import shipped_bundle

        directory = shipped_bundle(SHIPPED_MODULAR)
    output = ExperimentOutput(args.out, "modular_eval")
    digests = checkpoint_digests(directory)
    settings = {**{k: v for k, v in args.to_dict().items() if k not in ("out", "threads", "checkpoint")},
                "checkpoint_sha256": digests}
    store = output.store(settings, volatile=("tasks", "arms"))
    seeds = list(range(args.seed, args.seed + args.episodes))
    policy = None
    if "modular" in args.arms:
        policy = ModularCameraPolicy.from_pretrained(directory, bundle=resolve_bundle(args.bundle or None))
        missing = [t for t in args.tasks if t not in policy.estimators]
        if missing:
            raise ValueError(f"checkpoint {directory} has no estimator for {missing} (has {sorted(policy.estimators)})")
    for task in args.tasks:
        for arm in args.arms:
            def evaluate(arm=arm, task=task):
                if arm == "image_policy":
                    eps = image_policy_episodes(args.bundle, TASK_ENVS[task], seeds, args.max_steps)
                else:
                    eps = run_modular(policy, TASK_ENVS[task], task, seeds, args.max_steps, progress=True)
                return {"kind": "eval", "arm": arm, "task": task, "per_episode": eps}, None

            store.run(f"eval_{arm}_{task}", evaluate)
    records = [r for r in store.records() if r.get("kind") == "eval"]
    markdown, summary = tables(records)
    output.write({"settings": settings, "checkpoint": json.loads((directory / "modular.json").read_text()),
                  "summary": summary, "cells": records}, markdown=markdown)
    print(markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
