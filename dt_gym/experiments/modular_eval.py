"""Closed-loop success of a ModularCameraPolicy checkpoint against the image policy, paired by seed.

``dt-gym exp modular-policy`` fits and tries one estimator on validation seeds; this experiment evaluates a whole
:class:`~dt_gym.modular_policy.ModularCameraPolicy` checkpoint (default: the shipped one,
``dt_gym/assets/checkpoints/modular``) on every task it has an estimator for, beside the shipped image policy
unrefined, in one harness on the same seeds: the form a pre-registered held-out check takes
(``docs/preregistration/``). Arms:

* ``modular`` - the checkpoint through the policy object (:func:`~dt_gym.experiments.modular_policy.run_modular`:
  cameras -> frozen encoder -> estimator -> state policy; nothing privileged at run time);
* ``image_policy`` - the bundle's trajectory-guided policy, unrefined (``dt-gym eval --variants traj``);
* ``compare`` - a second ModularCameraPolicy directory (``--compare DIR``, e.g. the checkpoint a new one replaces),
  paired with ``modular`` in a second table.

``--compare-run DIR`` pairs ``modular`` with the ``compare`` cells another run of this experiment already computed
(``DIR/modular_eval.json``: its compare checkpoint, on the same seeds and tasks, checked), so several candidates are
each paired with one baseline run instead of rerunning it per candidate; the borrowed cells and their run are
named in the output, never put into this run's store.

``--task-state-policy TASK=DIR`` runs a task with another :class:`~dt_gym.models.state_policy.StateChunkPolicy`
than the checkpoint's (its weights rounded to ``--task-state-policy-dtype`` first, so what runs is what
``--export DIR`` then stores: the checkpoint with that task's own state policy).

Cells per (arm, task); each records the checkpoint's digests (and the override's), so cells of another checkpoint
never mix.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args

__all__ = ["ModularEvalArgs", "ARMS", "checkpoint_digests", "rounded_state_policy", "export", "borrowed_compare",
           "tables", "main"]

ARMS = ("image_policy", "modular", "compare")


@dataclass
class ModularEvalArgs(ExperimentArgs):
    out: str = "runs/modular_eval"  # output directory
    episodes: int = 100  # episodes per arm and task (seeds seed .. seed + episodes - 1)
    seed: int = 300_000  # first seed (validation 300000+; held-out only in a pre-registered run)
    checkpoint: str = ""  # ModularCameraPolicy directory (empty: the shipped dt_gym/assets/checkpoints/modular)
    bundle: str = ""  # checkpoint bundle: the image policy arm and the modular policy's encoder (empty: shipped)
    tasks: tuple[str, ...] = ("pick_place", "open_drawer", "close_drawer")  # ARX LIFT tasks
    arms: tuple[str, ...] = ("image_policy", "modular")  # image_policy, modular, compare (needs --compare)
    max_steps: int = 0  # cut every episode at this many steps (0: the task's limit; CI only)
    compare: str = ""  # a second ModularCameraPolicy directory: the arm "compare", paired with "modular"
    task_state_policy: tuple[str, ...] = ()  # TASK=DIR: run TASK with this StateChunkPolicy (the task's own)
    task_state_policy_dtype: str = "float32"  # the override's weights rounded to this (as --export stores them)
    export: str = ""  # write the evaluated policy (the checkpoint with its overrides) here
    compare_run: str = ""  # another modular-eval run's directory whose "compare" cells pair with "modular" here

    def __post_init__(self):
        super().__post_init__()
        from dt_gym.experiments.modular_policy import TASK_ENVS

        bad = [t for t in self.tasks if t not in TASK_ENVS] + [a for a in self.arms if a not in ARMS]
        if bad:
            raise ValueError(f"unknown tasks or arms {bad}; tasks: {', '.join(TASK_ENVS)}; arms: {', '.join(ARMS)}")
        if self.max_steps < 0:
            raise ValueError(f"max_steps must be >= 0, got {self.max_steps}")
        from dt_gym.checkpoint import WEIGHT_DTYPES

        for name in ("checkpoint", "compare"):
            d = getattr(self, name)
            if d and not (Path(d) / "modular.json").is_file():
                raise ValueError(f"{name}: no modular.json in {d} (a ModularCameraPolicy directory)")
        if self.compare_run and (self.compare or "compare" in self.arms):
            raise ValueError("compare_run borrows the arm 'compare' from another run: give it without --compare and "
                             "without the arm 'compare'")
        if self.compare_run and not (Path(self.compare_run) / "modular_eval.json").is_file():
            raise ValueError(f"compare_run: no modular_eval.json in {self.compare_run} (a dt-gym exp modular-eval "
                             f"output directory)")
        if "compare" in self.arms and not self.compare:
            # (--compare without the arm is fine: the process that runs only "modular" of a split run names it too,
            # so both write one store)
            raise ValueError("the arm 'compare' needs --compare DIR (the ModularCameraPolicy it runs)")
        if self.task_state_policy_dtype not in WEIGHT_DTYPES:
            raise ValueError(f"task_state_policy_dtype must be one of {', '.join(WEIGHT_DTYPES)}, got "
                             f"{self.task_state_policy_dtype!r}")
        for item in self.task_state_policy:
            task, sep, d = item.partition("=")
            if not sep or task not in TASK_ENVS or not (Path(d) / "config.json").is_file():
                raise ValueError(f"task_state_policy: {item!r} is not TASK=DIR with TASK one of "
                                 f"{', '.join(TASK_ENVS)} and DIR a StateChunkPolicy checkpoint")

    def overrides(self) -> dict[str, Path]:
        """``{task: state policy directory}`` of ``--task-state-policy``."""
        return {t: Path(d) for t, _, d in (i.partition("=") for i in self.task_state_policy)}


def checkpoint_digests(directory: str | Path) -> dict[str, str]:
    """``{relative path: sha256}`` of every weights file of a ModularCameraPolicy directory, plus its modular.json."""
    from dt_gym.models.object_estimator import file_sha256

    d = Path(directory)
    files = sorted([d / "modular.json", *d.glob("*/model.safetensors")])
    return {str(f.relative_to(d)): file_sha256(f) for f in files}


def rounded_state_policy(directory: str | Path, dtype: str):
    """The :class:`StateChunkPolicy` at ``directory`` with its parameters rounded to ``dtype`` (computing in float32,
    as it does once saved at that precision and loaded)."""
    import torch

    from dt_gym.checkpoint import WEIGHT_DTYPES
    from dt_gym.models.state_policy import StateChunkPolicy

    policy = StateChunkPolicy.from_pretrained(directory)
    with torch.no_grad():
        for p in policy.parameters():
            p.copy_(p.to(WEIGHT_DTYPES[dtype]).float())
    return policy


def export(source: str | Path, directory: str | Path, policy, overrides, dtype: str) -> Path:
    """Write ``policy`` (the checkpoint at ``source`` with the state policies of ``overrides``' tasks replaced) to
    ``directory``: ``source``'s files copied byte for byte, then the overriding state policies at ``dtype`` and a
    new ``modular.json``."""
    import shutil

    src, dst = Path(source).resolve(), Path(directory).resolve()
    if src != dst:
        shutil.copytree(src, dst, dirs_exist_ok=True)
    names = tuple(f"state_policy_{t}" for t in overrides)
    return policy.save_pretrained(dst, weights_dtype=dict.fromkeys(names, dtype), parts=names)


def borrowed_compare(run_dir: str | Path, tasks, seeds: list[int]) -> dict:
    """The ``compare`` cells of another modular-eval run (``run_dir/modular_eval.json``) for ``tasks``, each on
    exactly ``seeds``: ``{"dir", "compare_sha256", "cells"}``. A run that borrowed its own compare arm lends that
    one (``"dir"`` then names the run that computed it). Refused by name when a task is missing there or ran other
    seeds."""
    run = json.loads((Path(run_dir) / "modular_eval.json").read_text())
    digest = run.get("settings", {}).get("compare_sha256")
    cells = {c["task"]: c for c in run.get("cells", []) if c.get("kind") == "eval" and c.get("arm") == "compare"}
    source = run_dir
    if not cells and run.get("compare_run"):  # a candidate's run: its compare arm is the one it borrowed
        source, digest = run["compare_run"]["dir"], run["compare_run"]["compare_sha256"]
        cells = {c["task"]: c for c in run["compare_run"]["cells"]}
    missing = [t for t in tasks if t not in cells]
    if not digest or missing:
        raise ValueError(f"compare_run: {run_dir} has no compare arm for {missing or list(tasks)}")
    for t in tasks:
        theirs = [e["seed"] for e in cells[t]["per_episode"]]
        if theirs != seeds:
            raise ValueError(f"compare_run: {run_dir}'s compare arm of {t} ran seeds {theirs[0]}..{theirs[-1]} "
                             f"({len(theirs)}), this run {seeds[0]}..{seeds[-1]} ({len(seeds)})")
    return {"dir": str(source), "compare_sha256": digest, "cells": [cells[t] for t in tasks]}


def tables(cells: list[dict]) -> tuple[str, dict]:
    """Markdown and JSON summary: per task, each arm's success [Wilson 95%] (k/n), its paired difference to the
    image policy on the same seeds (+wins / -losses, exact McNemar p, and p after Holm over the tasks in the
    table), failure modes; with a ``compare`` arm, a second table pairs ``modular`` with it (Holm over its tasks)."""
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
    adjusted = holm({e["task"]: e["mcnemar_p"] for e in summary if "mcnemar_p" in e and e["arm"] == "modular"})
    rows = ["| task | arm | success [Wilson 95%] (k/n) | vs image policy: +wins / -losses | McNemar p | p (Holm) | "
            "failures |", "|---|---|---|---|---|---|---|"]
    for e in summary:
        vs, p, ph = "-", "-", "-"
        if "mcnemar_p" in e:
            vs, p = f"+{e['wins']} / -{e['losses']}", f"{e['mcnemar_p']:.3g}"
            if e["task"] in adjusted and e["arm"] == "modular":
                e["holm_p"] = adjusted[e["task"]]
                ph = f"{e['holm_p']:.3g}"
        rows.append(f"| {e['task']} | {e['arm']} | {format_rate(e['successes'], e['n'])} | {vs} | {p} | {ph} | "
                    f"{format_failures(e['failures'])} |")
    pairs = [{"task": t, **cell_summary(evals[(t, "modular")], evals[(t, "compare")])} for t in TASK_ENVS
             if (t, "modular") in evals and (t, "compare") in evals]
    out = {"arms": summary}
    if pairs:
        adjusted = holm({e["task"]: e["mcnemar_p"] for e in pairs})
        rows += ["", "| task | modular | compare | modular vs compare: +wins / -losses | McNemar p | p (Holm) |",
                 "|---|---|---|---|---|---|"]
        for e in pairs:
            e["holm_p"] = adjusted[e["task"]]
            k_cmp = e["successes"] - e["wins"] + e["losses"]
            rows.append(f"| {e['task']} | {format_rate(e['successes'], e['n'])} | {format_rate(k_cmp, e['n'])} | "
                        f"+{e['wins']} / -{e['losses']} | {e['mcnemar_p']:.3g} | {e['holm_p']:.3g} |")
        out["modular_vs_compare"] = pairs
    return "\n".join(rows), out


def main(argv=None) -> int:
    args = parse_experiment_args(ModularEvalArgs, argv, prog="dt-gym exp modular-eval", description=__doc__)
    from dt_gym.bundle import resolve_bundle
    from dt_gym.experiments.modular_policy import TASK_ENVS, run_modular
    from dt_gym.experiments.state_ceiling import image_policy_episodes
    from dt_gym.models.object_estimator import file_sha256
    from dt_gym.modular_policy import SHIPPED_MODULAR, ModularCameraPolicy

    if args.checkpoint:
        directory = Path(args.checkpoint)
    else:
        from dt_gym.assets import shipped_bundle

        directory = shipped_bundle(SHIPPED_MODULAR)
    output = ExperimentOutput(args.out, "modular_eval")
    digests = checkpoint_digests(directory)
    # settings a run without the newer options had stay as they were, so its store reopens
    new_options = ("compare", "task_state_policy", "task_state_policy_dtype", "export", "compare_run")
    settings = {**{k: v for k, v in args.to_dict().items() if k not in ("out", "threads", "checkpoint", *new_options)},
                "checkpoint_sha256": digests}
    overrides = args.overrides()
    if overrides:
        settings["task_state_policy_sha256"] = {t: file_sha256(d / "model.safetensors") for t, d in overrides.items()}
        settings["task_state_policy_dtype"] = args.task_state_policy_dtype
    if args.compare:
        settings["compare_sha256"] = checkpoint_digests(args.compare)
    seeds = list(range(args.seed, args.seed + args.episodes))
    # checked before any episode: a --compare-run that cannot pair must not cost the evaluation first
    borrowed = borrowed_compare(args.compare_run, args.tasks, seeds) if args.compare_run else None
    store = output.store(settings, volatile=("tasks", "arms"))
    bundle = resolve_bundle(args.bundle or None)
    policies = {}
    if "modular" in args.arms or args.export:
        base = ModularCameraPolicy.from_pretrained(directory, bundle=bundle)
        swapped = {t: rounded_state_policy(d, args.task_state_policy_dtype) for t, d in overrides.items()}
        try:  # the constructor checks each swapped policy (its task, its input size) by name
            policies["modular"] = ModularCameraPolicy(
                base.encoder_model, base.estimator_fits, base.state_policy, base.execute,
                encoder_sha256=base.encoder_sha256, task_state_policies={**base.task_state_policies, **swapped})
        except ValueError as e:
            raise ValueError(f"task_state_policy: {e}") from None
    if "compare" in args.arms:
        policies["compare"] = ModularCameraPolicy.from_pretrained(args.compare, bundle=bundle)
    for arm, policy in policies.items():
        missing = [t for t in args.tasks if t not in policy.estimators]
        if missing:
            raise ValueError(f"{arm} checkpoint has no estimator for {missing} (has {sorted(policy.estimators)})")
    for task in args.tasks:
        for arm in args.arms:
            def evaluate(arm=arm, task=task):
                if arm == "image_policy":
                    eps = image_policy_episodes(args.bundle, TASK_ENVS[task], seeds, args.max_steps)
                else:
                    eps = run_modular(policies[arm], TASK_ENVS[task], task, seeds, args.max_steps, progress=True)
                return {"kind": "eval", "arm": arm, "task": task, "per_episode": eps}, None

            store.run(f"eval_{arm}_{task}", evaluate)
    records = [r for r in store.records() if r.get("kind") == "eval"]
    markdown, summary = tables(records + (borrowed["cells"] if borrowed else []))
    output.write({"settings": settings, "checkpoint": json.loads((directory / "modular.json").read_text()),
                  "summary": summary, "cells": records, **({"compare_run": borrowed} if borrowed else {})},
                 markdown=markdown)
    print(markdown)
    if args.export:
        written = export(directory, args.export, policies["modular"], overrides, args.task_state_policy_dtype)
        print(f"wrote the policy to {written}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
