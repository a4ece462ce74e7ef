"""How much training budget is enough: closed-loop success of policy snapshots along training, per task.

    python -m dt_gym.experiments.budget_curve --run runs/reproduce --policies policy_traj policy_action_only \\
        --episodes 50 --seed 300000 --out runs/budget_curve

``dt-gym train-policy --save-every N`` (and ``dt-gym reproduce``) keeps the EMA weights every N steps in
``<policy>/step_<N>/``. Each snapshot is evaluated unrefined on validation seeds (a range disjoint from the
held-out 100000+ seeds the tables use), ``--episodes`` per task, and the plot shows success (Wilson 95%) against
training samples (steps x batch) per task and policy, with the failure modes of every evaluation in a table. Every
(policy, snapshot, task) cell is saved as it finishes, so an interrupted run resumes, and two processes with
different ``--policies`` can share the work (``--plot-only`` then draws everything found).

Which snapshot to ship is decided on these validation cells by :func:`select_snapshot`, a rule fixed before the
held-out evaluation: the last snapshot, unless an earlier one is better with a paired test (see there); the
"selection" table of ``budget_curve.md`` shows every snapshot's paired p against the last.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dt_gym.bundle import CheckpointBundle
from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["BudgetCurveArgs", "snapshots", "select_snapshot", "selection_table", "main"]

TASKS = ("dt_gym/ArxLift-PickPlace-v0", "dt_gym/ArxLift-OpenDrawer-v0", "dt_gym/ArxLift-CloseDrawer-v0")


def snapshots(policy_dir: Path, steps: list[int] | None = None) -> dict[int, Path]:
    """``{step: directory}`` of a policy's ``step_<N>/`` snapshots (all, or those in ``steps``)."""
    found = {int(d.name.removeprefix("step_")): d for d in policy_dir.glob("step_*") if (d / "config.json").is_file()}
    if steps:
        missing = sorted(set(steps) - set(found))
        if missing:
            raise FileNotFoundError(f"{policy_dir} has no snapshots for steps {missing} (has {sorted(found)})")
        found = {s: found[s] for s in steps}
    return dict(sorted(found.items()))


def _batch_size(policy_dir: Path, default: int) -> int:
    """The run's batch size (from its summary once training finished, else ``default``)."""
    summary = policy_dir / "train_summary.json"
    return int(json.loads(summary.read_text())["train"]["batch_size"]) if summary.is_file() else default


def evaluate_cell(policy_dir: Path, task: str, episodes: int, seed: int) -> dict:
    from dt_gym.evaluation.closed_loop import evaluate_variant
    from dt_gym.policy import DreamTrajectoryPolicy
    from dt_gym.refine import RefinerConfig

    policy = DreamTrajectoryPolicy.from_pretrained(policy_dir, refiner=RefinerConfig(predictor="none"))
    return evaluate_variant(policy, task, episodes, seed, 1, {"image_size": policy.config.image_size[0]}).to_dict()


def plot(cells: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dt_gym.evaluation.stats import wilson_interval

    tasks = sorted({c["env_id"] for c in cells})
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.6 * len(tasks), 3.4), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for i, pol in enumerate(dict.fromkeys(c["policy"] for c in cells)):  # every policy run found, own colour
            rows = sorted((c for c in cells if c["env_id"] == task and c["policy"] == pol), key=lambda c: c["samples"])
            if not rows:
                continue
            x = np.array([c["samples"] for c in rows]) / 1e3
            k, n = np.array([c["successes"] for c in rows]), np.array([c["episodes"] for c in rows])
            lo, hi = np.array([wilson_interval(a, b) for a, b in zip(k, n)]).T
            y = 100 * k / n
            style = "s--" if "action_only" in pol else "o-"
            ax.errorbar(x + 4 * i, y, yerr=[y - 100 * lo, 100 * hi - y], fmt=style, capsize=3, color=f"C{i}",
                        label=pol)  # x nudged per run so equal budgets stay readable
        ax.set_title(task.split("/")[-1].removesuffix("-v0"))
        ax.set_xlabel("training samples (thousands)")
        ax.set_ylabel("success (%)")
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def tables(cells: list[dict]) -> str:
    from dt_gym.evaluation.stats import format_rate

    lines = ["| policy | task | step | samples | success | failure modes |", "|---|---|---|---|---|---|"]
    for c in sorted(cells, key=lambda c: (c["policy"], c["env_id"], c["step"])):
        modes = ", ".join(f"{m} {n}" for m, n in sorted(c["failures"].items(), key=lambda kv: -kv[1])) or "-"
        lines.append(f"| {c['policy']} | {c['env_id'].split('/')[-1]} | {c['step']} | {c['samples']:,} | "
                     f"{format_rate(c['successes'], c['episodes'])} | {modes} |")
    return "\n".join(lines)


def _seeds(cell: dict) -> list[int]:
    return sorted(e["seed"] for e in cell["per_episode"])


def _by_seed(cell: dict) -> list[bool]:
    return [e["success"] for e in sorted(cell["per_episode"], key=lambda e: e["seed"])]


def select_snapshot(cells: list[dict], policy: str, alpha: float = 0.05) -> tuple[int, dict[int, dict]]:
    """The snapshot of ``policy`` to ship, from validation cells, and every snapshot's comparison with the last.

    Rule: the last snapshot (most training), unless an earlier one solves more validation episodes in total,
    is better than the last on some task with an exact McNemar p < ``alpha`` (paired by seed) and significantly
    worse on none; among such snapshots the one with the most successes wins. With 30-50 episodes per task a few
    episodes' difference is noise, and the rule does not chase it. Only snapshots evaluated on every task the last
    one was, on the same seeds, compete. Returns ``(step, {step: {"successes": total, "p": {task: p},
    "better": [tasks], "worse": [tasks]}})``.
    """
    from dt_gym.evaluation.stats import mcnemar_exact

    mine = {(c["step"], c["env_id"]): c for c in cells if c["policy"] == policy}
    if not mine:
        raise ValueError(f"no validation cells of policy {policy!r}")
    last = max(step for step, _ in mine)
    tasks = sorted(t for s, t in mine if s == last)
    report, chosen = {}, last
    for step in sorted({s for s, _ in mine}):
        if any((step, t) not in mine or _seeds(mine[step, t]) != _seeds(mine[last, t]) for t in tasks):
            continue
        row = {"successes": sum(mine[step, t]["successes"] for t in tasks), "p": {}, "better": [], "worse": []}
        for t in tasks:
            a, b = _by_seed(mine[step, t]), _by_seed(mine[last, t])
            p = 1.0 if step == last else mcnemar_exact(a, b)
            row["p"][t] = p
            if p < alpha:
                row["better" if sum(a) > sum(b) else "worse"].append(t)
        report[step] = row
    for step, row in report.items():
        if row["better"] and not row["worse"] and row["successes"] > report[chosen]["successes"]:
            chosen = step
    return chosen, report


def selection_table(cells: list[dict], alpha: float = 0.05) -> str:
    """Markdown: per policy and snapshot, validation successes over all tasks and the paired p against the
    last snapshot per task; the row :func:`select_snapshot` picks is marked."""
    lines = ["| policy | step | successes (all tasks) | paired p vs the last snapshot, per task | the rule picks |",
             "|---|---|---|---|---|"]
    for pol in sorted({c["policy"] for c in cells}):
        chosen, report = select_snapshot(cells, pol, alpha)
        for step, row in report.items():
            ps = ", ".join(f"{t.split('/')[-1].removesuffix('-v0')} {p:.2f}" for t, p in row["p"].items())
            lines.append(f"| {pol} | {step} | {row['successes']} | {ps} | {'**yes**' if step == chosen else ''} |")
    return "\n".join(lines)


@dataclass
class BudgetCurveArgs(ExperimentArgs):
    """Flags of ``dt-gym exp budget-curve``."""

    out: str = "runs/budget_curve"  # output directory: cells/, budget_curve.md, budget_curve.png
    episodes: int = 50  # validation episodes per (policy, snapshot, task)
    seed: int = 300_000  # validation seeds (never the held-out 100000+)
    run: str = "runs/reproduce"  # directory holding the policies' checkpoint folders
    policies: tuple[str, ...] = ("policy_traj", "policy_action_only")  # policy folders under --run
    steps: tuple[int, ...] = ()  # only these snapshots (default: all)
    tasks: tuple[str, ...] = TASKS  # env ids
    batch_size: int = 64  # training batch, while a run has no summary yet
    plot_only: bool = False  # only draw the cells already evaluated

    def __post_init__(self):
        super().__post_init__()
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")


def main(argv: list[str] | None = None) -> int:
    from dt_gym.evaluation.episode_job import checkpoint_digests

    args = parse_experiment_args(BudgetCurveArgs, argv, "dt-gym exp budget-curve", __doc__.split("\n")[0])
    output = ExperimentOutput(args.out, "budget_curve")
    # one store per output directory; a cell is one (policy, snapshot, task) on these seeds, and records the
    # snapshot's digest so a retrained run in the same folder is refused instead of resumed
    store = output.store({"seed": args.seed, "run": str(Path(args.run).resolve())})
    if not args.plot_only:
        for pol in args.policies:
            pdir = Path(args.run) / pol
            batch = _batch_size(pdir, args.batch_size)
            for step, sdir in snapshots(pdir, list(args.steps) or None).items():
                digest = checkpoint_digests(CheckpointBundle(policy_traj=sdir))["policy_traj"]
                for task in args.tasks:
                    def work(sdir=sdir, task=task, step=step, digest=digest, pol=pol, batch=batch):
                        r = evaluate_cell(sdir, task, args.episodes, args.seed)
                        r.update(policy=pol, step=step, samples=step * batch, snapshot=str(sdir), digest=digest)
                        print(f"{pol} step {step} {task}: {r['successes']}/{r['episodes']} {r['failures']}",
                              flush=True)
                        return r, None

                    r = store.run(f"{pol}_{step}_{task.split('/')[-1]}", work)
                    if r is not None and (r["episodes"] != args.episodes or r.get("digest", digest) != digest):
                        raise ValueError(f"{store.cells}: the {pol} step {step} {task} cell was evaluated with "
                                         f"{r['episodes']} episodes of snapshot {r.get('digest')}; this run asks "
                                         f"{args.episodes} of {digest}: use another --out")
    cells = store.records()
    if not cells:
        raise FileNotFoundError(f"no evaluated cells under {store.cells}")
    md = tables(cells) + "\n\nSelection (validation cells only; rule: `select_snapshot`):\n\n" + selection_table(cells)
    output.write(markdown=md, figure=lambda path: plot(cells, path))
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="budget-curve"))
