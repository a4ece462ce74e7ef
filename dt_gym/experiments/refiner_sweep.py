"""Closed-loop comparison of named refiner configurations, paired by seed against the unrefined policy.

    # choose on validation seeds (300000+) ...
    dt-gym exp refiner-sweep --configs unrefined paper policy16_consensus ... \\
        --episodes 20 --seed 300000 --out runs/refiner_sweep/validation
    # ... report on held-out seeds (100000+) that no choice looked at
    dt-gym exp refiner-sweep --configs unrefined paper default random_policy16 \\
        --episodes 30 --seed 100000 --out runs/refiner_sweep/heldout

Every (task, configuration) cell runs the same episode seeds with the trajectory-guided policy of ``--bundle``
(default: the shipped one) and stores every episode the moment it ends as a cell of
:class:`~dt_gym.experiments.cell_store.CellStore` (``OUT/cells/<task>__<config>__<seed>.json``): an interrupted sweep
resumes where it stopped, a rerun with more ``--episodes`` runs only the seeds it lacks, and processes sharing one
``--out`` never run a (task, configuration) twice (the one that finds it running skips it and says so). The table
(``sweep.md``) gives success with Wilson 95% intervals, the paired difference to ``unrefined`` and the exact
McNemar p-value of the discordant pairs, and the mean policy + refiner time per replan.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dt_gym.backends import BACKENDS, make_backend
from dt_gym.experiments.harness import ExperimentArgs, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main
from dt_gym.refine.presets import NAMED_CONFIGS, named_config

__all__ = ["RefinerSweepArgs", "CONFIGS", "refiner_for", "merge_cells", "sweep_markdown", "cells_from_store", "main"]

TASKS = ("dt_gym/ArxLift-PickPlace-v0", "dt_gym/ArxLift-OpenDrawer-v0", "dt_gym/ArxLift-CloseDrawer-v0")

# the sweep's configurations live with the refiner's presets (from_bundle runs them by name too)
CONFIGS = NAMED_CONFIGS
refiner_for = named_config


def _policy(bundle, name: str, task: str = ""):
    """Configuration ``name`` exactly as named; one scoring a reference policy gets the shipped modular camera
    policy of ``task`` (:func:`dt_gym.modular_policy.reference_for_env`)."""
    from dt_gym.policy import DreamTrajectoryPolicy

    reference = None
    if named_config(name).w_reference > 0:
        from dt_gym.modular_policy import reference_for_env

        reference = reference_for_env(task)
    return DreamTrajectoryPolicy.from_bundle(bundle, policy="traj", refiner=name, reference=reference)


def _key(task: str, name: str, seed: int) -> str:
    return f"{task.split('/')[-1]}__{name}__{seed}"


def _run_group(store, bundle, task: str, name: str, seeds: list[int], num_envs: int, backend=None) -> int:
    """Run the episodes of (task, configuration) that ``store`` lacks; each is stored the moment it ends.
    Returns how many ran (0 when another process holds this group: it is running them)."""
    from dt_gym.evaluation.closed_loop import evaluate_variant
    from dt_gym.experiments.cell_store import CellBusy

    todo = [s for s in seeds if not store.has(_key(task, name, s))]
    if not todo:
        return 0
    try:
        with store.claim(f"{task.split('/')[-1]}__{name}__running"):
            todo = [s for s in todo if not store.has(_key(task, name, s))]  # finished meanwhile elsewhere
            if not todo:
                return 0
            policy = _policy(bundle, name, task)
            rc = policy.refiner_config.to_dict()
            env_kwargs = {"image_size": policy.config.image_size[0]}
            if backend is not None and backend.name != "local":
                from dt_gym.evaluation.episode_job import job_for, run_episode

                job = job_for(bundle, task, policy.variant, refiner_for(name), env_kwargs=env_kwargs)

                def stored(seed, res):
                    store.put(_key(task, name, seed), {"env_id": task, "config": name, "refiner": rc,
                                                       **res["episode"], "timing_ms_per_replan": res["timing_ms"]})

                backend.run(run_episode, job, todo, stored, desc=f"{name} {task.split('/')[-1]}")
                return len(todo)

            def keep(ep):
                store.put(_key(task, name, ep.seed), {"env_id": task, "config": name, "refiner": rc, **ep.__dict__,
                                                      "timing_ms_per_replan": dict(policy.last_timing)})

            evaluate_variant(policy, task, len(todo), num_envs=num_envs, seeds=todo, on_episode=keep,
                             env_kwargs=env_kwargs)
            return len(todo)
    except CellBusy as e:
        print(f"{task} {name}: skipped, {e}", flush=True)
        return 0


def cells_from_store(store, seeds: list[int] | None = None) -> list[dict]:
    """Per-episode cells of the store grouped into one cell per (task, configuration), in the layout
    :func:`merge_cells` and :func:`sweep_markdown` read (``seeds``: only those)."""
    groups: dict[tuple, dict] = {}
    for rec in store.records():
        if seeds is not None and rec["seed"] not in seeds:
            continue
        g = groups.setdefault((rec["env_id"], rec["config"]), {
            "env_id": rec["env_id"], "config": rec["config"], "refiner": rec["refiner"], "per_episode": [],
            "timing": []})
        g["per_episode"].append({k: rec[k] for k in ("seed", "success", "steps", "replans", "failure",
                                                     "collisions", "actions_digest") if k in rec})
        g["timing"].append(rec.get("timing_ms_per_replan", {}))
    out = []
    for g in groups.values():
        eps = sorted(g.pop("per_episode"), key=lambda e: e["seed"])
        timing = g.pop("timing")
        keys = {k for t in timing for k in t}
        out.append({**g, "per_episode": eps, "episodes": len(eps), "successes": sum(e["success"] for e in eps),
                    "success_rate": sum(e["success"] for e in eps) / len(eps), "seed": eps[0]["seed"],
                    "timing_ms_per_replan": {k.removesuffix("_ms"): float(np.mean([t.get(k, 0.0) for t in timing]))
                                             for k in keys}})
    return out


def merge_cells(cells: list[dict]) -> list[dict]:
    """One cell per (task, configuration): runs over disjoint seed ranges (``--seed 100000`` and ``--seed 100050``
    ...) are pooled episode by episode; a seed run twice is an error (it would count twice)."""
    merged: dict[tuple, dict] = {}
    for c in cells:
        key = (c["env_id"], c["config"])
        if key not in merged:
            merged[key] = {**c, "per_episode": list(c["per_episode"])}
            continue
        m = merged[key]
        if m.get("refiner") != c.get("refiner"):  # e.g. "default" run before and after the defaults changed
            raise ValueError(f"{key[0]} {key[1]}: runs with different RefinerConfigs cannot be pooled")
        twice = {e["seed"] for e in m["per_episode"]} & {e["seed"] for e in c["per_episode"]}
        if twice:
            raise ValueError(f"{key[0]} {key[1]}: seeds {sorted(twice)[:3]}... were run twice; keep one run")
        m["per_episode"] += c["per_episode"]
        m["successes"] += c["successes"]
        m["episodes"] += c["episodes"]
        m["success_rate"] = m["successes"] / m["episodes"]
    return list(merged.values())


def sweep_markdown(cells: list[dict], configs: list[str] | None = None) -> str:
    """One row per (task, configuration): success, paired difference and McNemar p against ``unrefined``."""
    from dt_gym.evaluation.stats import format_rate, mcnemar_exact, paired_by_seed, paired_counts

    cells = merge_cells(cells)
    names = configs or list(dict.fromkeys(c["config"] for c in cells))
    lines = ["| task | refiner | success [Wilson 95%] (k/n) | vs unrefined: +wins / -losses | McNemar p "
             "| policy + refiner ms / replan |", "|---|---|---|---|---|---|"]
    for task in dict.fromkeys(c["env_id"] for c in cells):
        base = next((c for c in cells if c["env_id"] == task and c["config"] == "unrefined"), None)
        for name in names:
            c = next((x for x in cells if x["env_id"] == task and x["config"] == name), None)
            if c is None:
                continue
            paired, p = "-", "-"
            if base is not None and name != "unrefined":
                a, b = paired_by_seed(c, base)
                wins, losses = paired_counts(a, b)
                paired = f"+{wins} / -{losses}"
                p = f"{mcnemar_exact(a, b):.3f}"
            t = c.get("timing_ms_per_replan", {})
            ms = sum(v for k, v in t.items() if k != "env_per_chunk")  # every stage of the replan, not the env
            lines.append(f"| {task.split('/')[-1].removesuffix('-v0')} | {name} | "
                         f"{format_rate(c['successes'], c['episodes'])} | {paired} | {p} | {ms:.0f} |")
    # the average over tasks of each configuration
    lines += ["", "| refiner | mean success over tasks | tasks |", "|---|---|---|"]
    for name in names:
        rates = [c["success_rate"] for c in cells if c["config"] == name]
        if rates:
            lines.append(f"| {name} | {100 * np.mean(rates):.1f}% | {len(rates)} |")
    return "\n".join(lines)


@dataclass
class RefinerSweepArgs(ExperimentArgs):
    """Flags of ``dt-gym exp refiner-sweep``."""

    out: str = "runs/refiner_sweep/validation"  # output directory: cells/ and sweep.md
    episodes: int = 20  # episodes (seeds) per (task, configuration)
    seed: int = 300_000  # first episode seed: validation 300000+ to choose, held-out 100000+ to report
    bundle: str = ""  # checkpoint bundle ("": the shipped ARX LIFT one)
    configs: tuple[str, ...] = ("unrefined", "paper", "default")  # named configurations (dt_gym.refine.presets)
    tasks: tuple[str, ...] = TASKS  # env ids
    num_envs: int = 1  # vector envs per evaluation
    table_only: bool = False  # only write the table of the cells already run
    backend: str = "local"  # local, or ray (one episode per task)
    address: str = ""  # Ray cluster address (--backend ray; "": a local instance)

    def __post_init__(self):
        super().__post_init__()
        unknown = [c for c in self.configs if c not in CONFIGS]
        if unknown:
            raise ValueError(f"configs {unknown}: choose from {', '.join(sorted(CONFIGS))}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {self.num_envs}")


def main(argv: list[str] | None = None) -> int:
    args = parse_experiment_args(RefinerSweepArgs, argv, "dt-gym exp refiner-sweep", __doc__.split("\n")[0])
    from dt_gym.bundle import resolve_bundle
    from dt_gym.envs.errors import check_env_id
    from dt_gym.experiments.cell_store import CellStore
    from dt_gym.safe_io import atomic_write_text

    for task in args.tasks:  # an unknown id fails here, before any checkpoint or env is loaded
        check_env_id(task)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    legacy = out / "cells.json"  # sweeps before the cell store kept one JSON of whole cells (read, never written)
    old = json.loads(legacy.read_text()) if legacy.is_file() else []
    store = None if args.table_only and not (out / "store.json").is_file() else CellStore(
        out, {"bundle": str(args.bundle or None)})
    if not args.table_only:
        bundle = resolve_bundle(args.bundle or None)
        seeds = list(range(args.seed, args.seed + args.episodes))
        backend = make_backend(args.backend, args.address or None)
        try:
            for task in args.tasks:
                for name in args.configs:
                    ran = _run_group(store, bundle, task, name, seeds, args.num_envs, backend)
                    done = [store.get(_key(task, name, s)) for s in seeds if store.has(_key(task, name, s))]
                    print(f"{task} {name}: {sum(r['success'] for r in done)}/{len(done)} ({ran} run now)",
                          flush=True)
        finally:
            backend.close()
    md = sweep_markdown(old + (cells_from_store(store) if store is not None else []))
    atomic_write_text(out / "sweep.md", md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="refiner-sweep"))
