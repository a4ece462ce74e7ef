"""Success of the modular camera policy against estimator rounds (labels from its own rollouts), per task.

Reads the committed runs of ``dt-gym exp modular-policy`` (``RESULTS/*/modular_policy.json``) that were evaluated on
the same validation seeds, and gives, per task and number of estimator rounds: the on-policy frames labelled so far
(each round adds the frames of 60 rollouts to the 60 expert episodes' frames), the rollouts' own success in each
round, and the validation success [Wilson 95%]; the image policy and the state policy with true positions on the
same seeds are the floor and the ceiling. The figure is the curve a user with a bigger budget reads: whether more
rounds would buy more.

    dt-gym exp modular-curve                      # docs/results/modular_policy -> docs/results/modular_policy/curve
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args

__all__ = ["ModularCurveArgs", "collect_runs", "curve_table", "main"]


@dataclass
class ModularCurveArgs(ExperimentArgs):
    out: str = "docs/results/modular_policy/curve"  # output directory
    results: str = "docs/results/modular_policy"  # directory of modular-policy run directories
    seed: int = 300_000  # the evaluation seeds' first one: runs on other seeds are left out
    episodes: int = 100  # and their number


def collect_runs(results: str | Path, seed: int, episodes: int, root: str | Path = ".") -> list[dict]:
    """``[{task, rounds, onpolicy_frames, rollout_success, eval, baselines}]`` of every run in ``results`` whose
    evaluation used seeds ``seed .. seed + episodes - 1`` (each run's ``baseline`` file is read relative to
    ``root``, the repository); ``ValueError`` if two runs claim the same (task, rounds). The curve is the shipped
    recipe's: a run whose estimator rounds rolled out another state policy than the default DART one (a follow-up
    study's) is left out."""
    from dt_gym.experiments.modular_policy import ModularPolicyArgs

    want = list(range(seed, seed + episodes))
    runs: dict[tuple[str, int], dict] = {}
    for path in sorted(Path(results).glob("*/modular_policy.json")):
        data = json.loads(path.read_text())
        ev = next(c for c in data["cells"] if c.get("kind") == "eval")
        s = data["settings"]
        if [e["seed"] for e in ev["per_episode"]] != want or s.get(
                "state_policy", ModularPolicyArgs.state_policy) != ModularPolicyArgs.state_policy:
            continue
        key = (s["task"], int(s.get("estimator_rounds", 0)))
        if key in runs:
            raise ValueError(f"{path.parent} and {runs[key]['dir']} both hold {key[0]} at {key[1]} rounds")
        rounds = [c for c in data["cells"] if c.get("kind") == "frames"]
        base_path = Path(root) / s["baseline"]
        base = json.loads(base_path.read_text())["cells"] if base_path.is_file() else []
        runs[key] = {"dir": str(path.parent), "task": key[0], "rounds": key[1],
                     "onpolicy_frames": sum(c["frames"] for c in rounds),
                     "rollout_success": [f"{c['success']}/{c['episodes']}" for c in rounds], "eval": ev,
                     "baselines": {b["arm"]: b for b in base if b["task"] == key[0]
                                   and not b.get("position_noise_cm") and b["arm"] in ("image_policy", "state_dart")}}
    return [runs[k] for k in sorted(runs, key=lambda k: (("pick_place", "open_drawer", "close_drawer").index(k[0]),
                                                         k[1]))]


def _rate(eps: list[dict], seeds: set[int]) -> tuple[int, int]:
    picked = [e for e in eps if e["seed"] in seeds]
    return sum(e["success"] for e in picked), len(picked)


def curve_table(runs: list[dict]) -> tuple[str, list[dict]]:
    """Markdown and rows: per task and rounds, the frames labelled, each round's rollout success, the validation
    success [Wilson 95%], and the image policy / true-position state policy on the same seeds."""
    from dt_gym.evaluation.stats import format_rate, wilson_interval

    rows = ["| task | estimator rounds | on-policy frames labelled | rollouts' success per round | validation success "
            "[Wilson 95%] (k/n) | image policy | state_dart, true positions |", "|---|---|---|---|---|---|---|"]
    out = []
    for r in runs:
        seeds = {e["seed"] for e in r["eval"]["per_episode"]}
        k, n = _rate(r["eval"]["per_episode"], seeds)
        refs = {arm: _rate(b["per_episode"], seeds) for arm, b in r["baselines"].items()}
        out.append({"task": r["task"], "rounds": r["rounds"], "onpolicy_frames": r["onpolicy_frames"],
                    "successes": k, "n": n, "wilson95": list(wilson_interval(k, n)),
                    **{f"{arm}_successes": v[0] for arm, v in refs.items()}})
        ref = {arm: f"{v[0]}/{v[1]}" if v[1] else "-" for arm, v in refs.items()}
        rows.append(f"| {r['task']} | {r['rounds']} | {r['onpolicy_frames']} | {', '.join(r['rollout_success']) or '-'}"
                    f" | {format_rate(k, n)} | {ref.get('image_policy', '-')} | {ref.get('state_dart', '-')} |")
    return "\n".join(rows), out


def _figure(rows: list[dict]):
    def draw(path: Path) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 3.8))
        for task in dict.fromkeys(r["task"] for r in rows):
            pts = [r for r in rows if r["task"] == task]
            x = [r["rounds"] for r in pts]
            y = [100 * r["successes"] / r["n"] for r in pts]
            err = [[v - 100 * r["wilson95"][0] for v, r in zip(y, pts)],
                   [100 * r["wilson95"][1] - v for v, r in zip(y, pts)]]
            line = ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=f"{task}: modular")[0]
            for arm, style in (("image_policy", ":"), ("state_dart", "--")):
                if f"{arm}_successes" in pts[0]:
                    ax.axhline(100 * pts[0][f"{arm}_successes"] / pts[0]["n"], color=line.get_color(), ls=style,
                               lw=1, label=f"{task}: {'image policy' if arm == 'image_policy' else 'true positions'}")
        ax.set_xlabel("estimator rounds on its own rollouts (60 rollouts labelled per round)")
        ax.set_ylabel("validation success % [Wilson 95%]")
        ax.set_ylim(0, 105)
        ax.set_xticks(sorted({r["rounds"] for r in rows}))
        ax.legend(fontsize=6, ncol=3, loc="lower center", bbox_to_anchor=(0.5, 0.14))
        ax.set_title("modular camera policy: success against labels from its own rollouts", fontsize=9)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)

    return draw


def main(argv=None) -> int:
    args = parse_experiment_args(ModularCurveArgs, argv, prog="dt-gym exp modular-curve", description=__doc__)
    runs = collect_runs(args.results, args.seed, args.episodes)
    if not runs:
        raise ValueError(f"results: no modular-policy run in {args.results} evaluated seeds {args.seed}.."
                         f"{args.seed + args.episodes - 1}")
    markdown, rows = curve_table(runs)
    ExperimentOutput(args.out, "modular_curve").write(
        {"settings": {"results": args.results, "seed": args.seed, "episodes": args.episodes},
         "runs": [r["dir"] for r in runs], "rows": rows}, markdown=markdown, figure=_figure(rows))
    print(markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
