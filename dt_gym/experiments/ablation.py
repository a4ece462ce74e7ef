"""The ablation table (paper Table "Ablation analysis") on our tasks, plus the selection baselines.

    python -m dt_gym.experiments.ablation --bundle runs/reproduce --episodes 100 --oracle-episodes 20 \\
        --out docs/results/ablation_arx

Variants: action-only, trajectory-guided (no refiner), DT (world-model refiner), and with the same candidate
sets the ``random`` selection (is it just noise injection?) and the ``oracle`` selection (candidates scored by
true simulator rollouts: how much of the gap a perfect world model would close). Every variant runs the same
seeds per task. One resumable cell per (task, variant) in ``OUT/cells``; writes ``ablation.md``, ``ablation.json`` and
``ablation.png`` (success with Wilson 95% bars).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, args_from_namespace, experiment_parser
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["ARX_TASKS", "AblationArgs", "run_ablation", "merge", "main"]

ARX_TASKS = {"dt_gym/ArxLift-PickPlace-v0": "Fruit pick-and-place", "dt_gym/ArxLift-OpenDrawer-v0": "Open drawer",
             "dt_gym/ArxLift-CloseDrawer-v0": "Close drawer"}


def _plot(results: list[dict], names: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dt_gym.evaluation.closed_loop import VARIANTS
    from dt_gym.evaluation.stats import wilson_interval

    envs = list(dict.fromkeys(r["env_id"] for r in results))
    variants = [v for v in VARIANTS if any(r["variant"] == v for r in results)]
    fig, ax = plt.subplots(figsize=(2.2 + 1.6 * len(envs), 3.6))
    w = 0.8 / len(variants)
    for k, v in enumerate(variants):
        xs, ys, lo, hi = [], [], [], []
        for i, e in enumerate(envs):
            r = next((x for x in results if x["env_id"] == e and x["variant"] == v), None)
            if r is None:
                continue
            xs.append(i + (k - (len(variants) - 1) / 2) * w)
            # bars from the counts, not the stored interval: results of older runs carry older rounding
            rate = r["successes"] / r["episodes"]
            low, high = wilson_interval(r["successes"], r["episodes"])
            ys.append(100 * rate)
            lo.append(100 * (rate - low))
            hi.append(100 * (high - rate))
        ax.bar(xs, ys, w, yerr=[lo, hi], capsize=2, label=v)
    ax.set_xticks(range(len(envs)), [names.get(e, e) for e in envs])
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8, ncol=len(variants))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@dataclass
class AblationArgs(ExperimentArgs):
    """Flags of ``dt-gym exp ablation``."""

    out: str = "docs/results/ablation_arx"  # output directory: cells/, ablation.json, ablation.md, ablation.png
    episodes: int = 100  # episodes per (task, variant)
    seed: int = 100_000  # first seed (the held-out table; choose settings on 300000+)
    bundle: str = ""  # checkpoint bundle directory ("": the shipped ARX LIFT one)
    variants: str = "action_only,traj,dt,random,oracle"  # comma-separated variant names
    oracle_episodes: int = 20  # episodes of the oracle (it costs N x H physics steps per replan)
    tasks: tuple[str, ...] = tuple(ARX_TASKS)  # env ids
    num_envs: int = 2  # vector envs per evaluation (per-episode seeding: outcomes do not depend on it)
    merge: tuple[str, ...] = ()  # only merge these finished output directories into --out

    def __post_init__(self):
        super().__post_init__()
        if self.oracle_episodes < 1 or self.num_envs < 1:
            raise ValueError(f"oracle_episodes and num_envs must be >= 1, got {self.oracle_episodes}, "
                             f"{self.num_envs}")


def _cell_key(env_id: str, variant: str) -> str:
    return f"{env_id.split('/')[-1]}_{variant}"


def _store(out: Path, ckpt, seed: int, refiner, env_kwargs: dict | None):
    """The ablation's cell store: one cell per (task, variant). Its settings are what decide an episode's outcome
    (checkpoints, seeds, refiner, env options), so a resume never pools two configurations; a directory written
    before the cell store (``ablation.json`` only) is taken over as cells."""
    from dt_gym.evaluation.episode_job import checkpoint_digests

    output = ExperimentOutput(out, "ablation")
    store = output.store({"checkpoints": checkpoint_digests(ckpt), "seed": seed,
                          "refiner": None if refiner is None else refiner.to_dict(), "env_kwargs": env_kwargs or {}})
    legacy = output.path(".json")
    if not store.keys() and legacy.is_file():
        for rec in json.loads(legacy.read_text())["results"]:
            store.put(_cell_key(rec["env_id"], rec["variant"]), rec)
    return output, store


def run_ablation(bundle: str | None, tasks: dict, variants: list[str], episodes: int, oracle_episodes: int,
                 out: Path, seed: int = 100_000, num_envs: int = 2, env_kwargs: dict | None = None,
                 refiner=None) -> list[dict]:
    """Every variant on every task (same seeds), one resumable cell per (task, variant) in ``out/cells``;
    ``refiner`` is the :class:`~dt_gym.refine.RefinerConfig` of the refined variants (default: dt_gym's)."""
    from dt_gym.bundle import resolve_bundle
    from dt_gym.evaluation.closed_loop import evaluate_variant
    from dt_gym.policy import DreamTrajectoryPolicy

    ckpt = resolve_bundle(bundle)
    output, store = _store(Path(out), ckpt, seed, refiner, env_kwargs)
    for env_id in tasks:
        for v in variants:
            n = oracle_episodes if v == "oracle" else episodes

            def work(env_id=env_id, v=v, n=n):
                policy = DreamTrajectoryPolicy.from_bundle(ckpt, v, refiner=refiner)
                t = time.time()
                r = evaluate_variant(policy, env_id, n, seed, num_envs,
                                     {"image_size": policy.config.image_size[0], **(env_kwargs or {})})
                print(f"{env_id} {v}: {r.successes}/{len(r.episodes)}", flush=True)
                return r.to_dict() | {"wall_s": round(time.time() - t, 1)}, None

            rec = store.run(_cell_key(env_id, v), work)
            if rec is not None and rec["episodes"] != n:
                raise ValueError(f"{store.cells}: the {env_id} {v} cell holds {rec['episodes']} episodes, this run "
                                 f"asks {n}; use another --out")
    results = [r for r in store.records() if r["env_id"] in tasks and r["variant"] in variants]
    _write(output, results, tasks)
    return results


def _write(output: ExperimentOutput, results: list[dict], tasks: dict, **extra) -> None:
    from dt_gym.evaluation.closed_loop import ablation_markdown

    md = ablation_markdown(results, tasks)
    output.write({"results": results, "tasks": tasks, **extra}, md, lambda path: _plot(results, tasks, path))
    print(md)


def merge(out: Path, parts: list[str], tasks: dict) -> list[dict]:
    """Combine the outputs of runs made in parallel (e.g. one process per task) into one table: each part's
    cells (or, for a part written before the cell store, its ``ablation.json``)."""
    from dt_gym.experiments.cell_store import CellStore

    results = []
    for part in map(Path, parts):
        if (part / "store.json").is_file():
            results += CellStore(part, json.loads((part / "store.json").read_text())["settings"]).records()
        elif (part / "ablation.json").is_file():
            results += json.loads((part / "ablation.json").read_text())["results"]
        else:
            raise FileNotFoundError(f"--merge {part}: no cells (store.json) and no ablation.json there")
    _write(ExperimentOutput(out, "ablation"), results, tasks, merged_from=list(parts))
    return results


def main(argv: list[str] | None = None) -> int:
    from dt_gym.evaluation.eval_cli import (
        add_refiner_arguments,
        check_variants_keep_flags,
        parse_variants,
        refiner_from_args,
    )

    parser = experiment_parser(AblationArgs, "dt-gym exp ablation", __doc__.split("\n")[0])
    add_refiner_arguments(parser)
    ns = parser.parse_args(argv)
    args = args_from_namespace(parser, ns, AblationArgs)
    tasks = {t: ARX_TASKS.get(t, t.split("/")[-1]) for t in args.tasks}
    variants = parse_variants(args.variants)
    check_variants_keep_flags(variants, ns)
    if args.merge:
        merge(Path(args.out), list(args.merge), tasks)
        return 0
    run_ablation(args.bundle or None, tasks, variants, args.episodes,
                 args.oracle_episodes, Path(args.out), args.seed, args.num_envs, refiner=refiner_from_args(ns))
    return 0


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    raise SystemExit(run_experiment_main(main, name="ablation"))
