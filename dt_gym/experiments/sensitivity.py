"""Refiner sensitivity: closed-loop success and latency against the number of candidates N and the
perturbation scale sigma (the paper fixes N = 30, sigma = 0.05).

    python -m dt_gym.experiments.sensitivity --task dt_gym/ArxLift-PickPlace-v0 --episodes 50 \\
        --out docs/results/sensitivity_arx

N sweeps {1, 8, 16, 30, 64} at sigma = 0.05 (N = 1 is the unrefined policy); sigma sweeps {0.02, 0.05, 0.1} at
N = 30. Every setting runs the same seeds. Writes ``sensitivity.md``/``.json`` and ``sensitivity.png``.
"""

from __future__ import annotations

import json
from pathlib import Path

from dt_gym.cli_args import OneLineParser, nonnegative_int, positive_int
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dt_gym.bundle import resolve_bundle
    from dt_gym.evaluation.closed_loop import evaluate_variant
    from dt_gym.evaluation.stats import format_rate
    from dt_gym.policy import DreamTrajectoryPolicy
    from dt_gym.refine import RefinerConfig

    p = OneLineParser(prog="dt-gym exp sensitivity", description=__doc__.split("\n")[0])
    p.add_argument("--bundle", default=None)
    p.add_argument("--task", nargs="+", default=["dt_gym/ArxLift-PickPlace-v0"])
    p.add_argument("--episodes", type=positive_int, default=50)
    p.add_argument("--candidates", type=positive_int, nargs="+", default=[1, 8, 16, 30, 64])
    p.add_argument("--sigmas", type=float, nargs="+", default=[0.02, 0.05, 0.1])
    p.add_argument("--num-envs", type=positive_int, default=2)
    p.add_argument("--seed", type=nonnegative_int, default=100_000)
    p.add_argument("--out", default="docs/results/sensitivity_arx")
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch CPU threads (1 when other jobs share the CPU)")
    args = p.parse_args(argv)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    ckpt = resolve_bundle(args.bundle)
    paper = RefinerConfig.paper()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "sensitivity.json"
    rows = json.loads(path.read_text())["rows"] if path.is_file() else []
    settings = [(n, paper.sigma) for n in args.candidates]
    settings += [(paper.num_candidates, s) for s in args.sigmas if s != paper.sigma]
    for task in args.task:
        for n, sigma in settings:
            if any(r["task"] == task and r["N"] == n and r["sigma"] == sigma for r in rows):
                continue
            policy = DreamTrajectoryPolicy.from_bundle(ckpt, "dt", refiner=RefinerConfig(num_candidates=n, sigma=sigma))
            r = evaluate_variant(policy, task, args.episodes, args.seed, args.num_envs,
                                 {"image_size": policy.config.image_size[0]})
            rows.append({"task": task, "N": n, "sigma": sigma, "successes": r.successes, "episodes": len(r.episodes),
                         "success_rate": r.successes / len(r.episodes),
                         "refine_ms": r.timing_ms["world_model"] + r.timing_ms["refiner"],
                         "policy_ms": r.timing_ms["policy"]})
            path.write_text(json.dumps({"rows": rows}, indent=1))
            print(f"{task} N={n} sigma={sigma}: {format_rate(r.successes, len(r.episodes))}, "
                  f"refine {rows[-1]['refine_ms']:.1f} ms")
    lines = ["| task | N | sigma | success | refine latency / replan (ms) | policy latency (ms) |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['task'].split('/')[-1]} | {r['N']} | {r['sigma']} | {format_rate(r['successes'], r['episodes'])} "
              f"| {r['refine_ms']:.1f} | {r['policy_ms']:.1f} |" for r in rows]
    (out / "sensitivity.md").write_text("\n".join(lines) + "\n")
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    for task in args.task:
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
    fig.savefig(out / "sensitivity.png", dpi=120)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="sensitivity"))
