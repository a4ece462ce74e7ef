"""Refiner sensitivity: closed-loop success and latency against the number of candidates N and the
perturbation scale sigma (the paper fixes N = 30, sigma = 0.05).

    python -m dt_gym.experiments.sensitivity --task dt_gym/ArxLift-PickPlace-v0 --episodes 50 \\
        --out docs/results/sensitivity_arx

N sweeps {1, 8, 16, 30, 64} at sigma = 0.05 (N = 1 is the unrefined policy); sigma sweeps {0.02, 0.05, 0.1} at
N = 30, each with the paper's rule. Every setting runs the same seeds, one resumable cell per (task, N, sigma)
with every episode; writes ``sensitivity.md``/``.json`` and ``sensitivity.png``.
"""

from __future__ import annotations

from dataclasses import dataclass

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["SensitivityArgs", "main"]


@dataclass
class SensitivityArgs(ExperimentArgs):
    """Flags of ``dt-gym exp sensitivity``."""

    out: str = "docs/results/sensitivity_arx"  # output directory: cells/, sensitivity.json, .md and .png
    episodes: int = 50  # episodes per (task, N, sigma)
    seed: int = 100_000  # first seed (choose settings on 300000+)
    bundle: str = ""  # checkpoint bundle ("": the shipped one)
    task: tuple[str, ...] = ("dt_gym/ArxLift-PickPlace-v0",)  # env ids
    candidates: tuple[int, ...] = (1, 8, 16, 30, 64)  # N values, at the paper's sigma
    sigmas: tuple[float, ...] = (0.02, 0.05, 0.1)  # sigma values, at the paper's N
    num_envs: int = 2  # vector envs per evaluation

    def __post_init__(self):
        super().__post_init__()
        if min(self.candidates) < 1 or self.num_envs < 1:
            raise ValueError("every N and num_envs must be >= 1")
        if not all(0.0 < s < 1.0 for s in self.sigmas):
            raise ValueError(f"every sigma must be in (0, 1), got {self.sigmas}")


def _plot(rows: list[dict], tasks, paper, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    for task in tasks:
        ns = sorted((r for r in rows if r["task"] == task and r["sigma"] == paper.sigma), key=lambda r: r["N"])
        ss = sorted((r for r in rows if r["task"] == task and r["N"] == paper.num_candidates),
                    key=lambda r: r["sigma"])
        lab = task.split("/")[-1]
        axes[0].plot([r["N"] for r in ns], [100 * r["success_rate"] for r in ns], "o-", label=lab)
        axes[1].plot([r["N"] for r in ns], [r["refine_ms"] for r in ns], "o-", label=lab)
        axes[2].plot([r["sigma"] for r in ss], [100 * r["success_rate"] for r in ss], "o-", label=lab)
    for ax, (xl, yl) in zip(axes, [("N candidates", "success (%)"), ("N candidates", "refine ms / replan"),
                                   ("sigma", "success (%)")]):
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    from dt_gym.bundle import resolve_bundle
    from dt_gym.evaluation.closed_loop import evaluate_variant
    from dt_gym.evaluation.episode_job import checkpoint_digests
    from dt_gym.evaluation.stats import format_rate
    from dt_gym.policy import DreamTrajectoryPolicy
    from dt_gym.refine import RefinerConfig

    args = parse_experiment_args(SensitivityArgs, argv, "dt-gym exp sensitivity", __doc__.split("\n")[0])
    ckpt = resolve_bundle(args.bundle or None)
    paper = RefinerConfig.paper()
    output = ExperimentOutput(args.out, "sensitivity")
    store = output.store({"checkpoints": checkpoint_digests(ckpt), "seed": args.seed, "episodes": args.episodes})
    settings = [(n, paper.sigma) for n in args.candidates]
    settings += [(paper.num_candidates, s) for s in args.sigmas if s != paper.sigma]
    rows = []
    for task in args.task:
        for n, sigma in settings:
            def work(task=task, n=n, sigma=sigma):
                # the paper's rule (AR(1) perturbations of the proposal, plan agreement, argmax) at (N, sigma),
                # run exactly as given: the study is of the perturbation, whatever dt_gym's default becomes
                policy = DreamTrajectoryPolicy.from_bundle(
                    ckpt, policy="traj", refiner=RefinerConfig.paper(num_candidates=n, sigma=sigma))
                r = evaluate_variant(policy, task, args.episodes, args.seed, args.num_envs,
                                     {"image_size": policy.config.image_size[0]})
                row = {"task": task, "N": n, "sigma": sigma, "successes": r.successes, "episodes": len(r.episodes),
                       "success_rate": r.successes / len(r.episodes),
                       "refine_ms": r.timing_ms["world_model"] + r.timing_ms["refiner"],
                       "policy_ms": r.timing_ms["policy"],
                       "per_episode": [{"seed": e.seed, "success": e.success, "failure": e.failure}
                                       for e in r.episodes]}
                print(f"{task} N={n} sigma={sigma}: {format_rate(r.successes, len(r.episodes))}, "
                      f"refine {row['refine_ms']:.1f} ms", flush=True)
                return row, None

            row = store.run(f"{task.split('/')[-1]}_N{n}_sigma{sigma}", work)
            if row is not None:
                rows.append(row)
    lines = ["| task | N | sigma | success | refine latency / replan (ms) | policy latency (ms) |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['task'].split('/')[-1]} | {r['N']} | {r['sigma']} | {format_rate(r['successes'], r['episodes'])} "
              f"| {r['refine_ms']:.1f} | {r['policy_ms']:.1f} |" for r in rows]
    output.write({"rows": rows}, "\n".join(lines), lambda path: _plot(rows, args.task, paper, path))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="sensitivity"))
