"""The ablation table (paper Table "Ablation analysis") on our tasks, plus the selection baselines.

    python -m dt_gym.experiments.ablation --bundle runs/reproduce --episodes 100 --oracle-episodes 20 \\
        --out docs/results/ablation_arx

Variants: action-only, trajectory-guided (no refiner), DT (world-model refiner), and with the same candidate
sets the ``random`` selection (is it just noise injection?) and the ``oracle`` selection (candidates scored by
true simulator rollouts: how much of the gap a perfect world model would close). Every variant runs the same
seeds per task. Writes ``ablation.md``, ``ablation.json`` and ``ablation.png`` (success with Wilson 95% bars).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from dt_gym.cli_args import OneLineParser, nonnegative_int, positive_int
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["ARX_TASKS", "run_ablation", "main"]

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


def run_ablation(bundle: str | None, tasks: dict, variants: list[str], episodes: int, oracle_episodes: int,
                 out: Path, seed: int = 100_000, num_envs: int = 2, env_kwargs: dict | None = None,
                 refiner=None) -> list[dict]:
    """Every variant on every task (same seeds), resuming from ``out/ablation.json``; ``refiner`` is the
    :class:`~dt_gym.refine.RefinerConfig` of the refined variants (default: the paper's)."""
    from dt_gym.bundle import resolve_bundle
    from dt_gym.evaluation.closed_loop import ablation_markdown, evaluate_variant
    from dt_gym.policy import DreamTrajectoryPolicy

    ckpt = resolve_bundle(bundle)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "ablation.json"
    results = json.loads(path.read_text())["results"] if path.is_file() else []  # resume a partial run
    for env_id in tasks:
        for v in variants:
            if any(r["env_id"] == env_id and r["variant"] == v for r in results):
                continue
            policy = DreamTrajectoryPolicy.from_bundle(ckpt, v, refiner=refiner)
            size = policy.config.image_size[0]
            n = oracle_episodes if v == "oracle" else episodes
            t = time.time()
            r = evaluate_variant(policy, env_id, n, seed, num_envs, {"image_size": size, **(env_kwargs or {})})
            rec = r.to_dict()
            rec["wall_s"] = round(time.time() - t, 1)
            results.append(rec)
            path.write_text(json.dumps({"results": results, "tasks": tasks}, indent=1))
            print(f"{env_id} {v}: {r.successes}/{len(r.episodes)}")
    md = ablation_markdown(results, tasks)
    (out / "ablation.md").write_text(md + "\n")
    _plot(results, tasks, out / "ablation.png")
    print(md)
    return results


def merge(out: Path, parts: list[str], tasks: dict) -> list[dict]:
    """Combine the ``ablation.json`` of runs made in parallel (e.g. one process per task) into one table."""
    from dt_gym.evaluation.closed_loop import ablation_markdown

    results = [r for part in parts for r in json.loads((Path(part) / "ablation.json").read_text())["results"]]
    out.mkdir(parents=True, exist_ok=True)
    (out / "ablation.json").write_text(json.dumps({"results": results, "tasks": tasks, "merged_from": parts},
                                                  indent=1))
    md = ablation_markdown(results, tasks)
    (out / "ablation.md").write_text(md + "\n")
    _plot(results, tasks, out / "ablation.png")
    print(md)
    return results


def main(argv: list[str] | None = None) -> int:
    from dt_gym.evaluation.eval_cli import add_refiner_arguments, parse_variants, refiner_from_args

    p = OneLineParser(prog="dt-gym exp ablation", description=__doc__.split("\n")[0])
    p.add_argument("--bundle", default=None, help="checkpoint bundle (default: the shipped ARX LIFT one)")
    p.add_argument("--variants", default="action_only,traj,dt,random,oracle")
    p.add_argument("--episodes", type=positive_int, default=100)
    p.add_argument("--oracle-episodes", type=positive_int, default=20,
                   help="the oracle costs N x H physics steps per replan")
    p.add_argument("--tasks", nargs="+", default=list(ARX_TASKS))
    p.add_argument("--num-envs", type=positive_int, default=2)
    p.add_argument("--seed", type=nonnegative_int, default=100_000)
    p.add_argument("--out", default="docs/results/ablation_arx")
    p.add_argument("--merge", nargs="+", default=None, help="only merge these finished output directories into --out")
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch CPU threads (1 when other jobs share the CPU)")
    add_refiner_arguments(p)
    args = p.parse_args(argv)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    tasks = {t: ARX_TASKS.get(t, t.split("/")[-1]) for t in args.tasks}
    if args.merge:
        merge(Path(args.out), args.merge, tasks)
        return 0
    run_ablation(args.bundle, tasks, parse_variants(args.variants), args.episodes,
                 args.oracle_episodes, Path(args.out), args.seed, args.num_envs, refiner=refiner_from_args(args))
    return 0


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    raise SystemExit(run_experiment_main(main, name="ablation"))
