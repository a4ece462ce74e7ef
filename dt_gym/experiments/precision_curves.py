"""fp32 vs bf16 training, same data, seed and budget: do the loss curves agree? (issue: faster training at
unchanged loss).

    dt-gym exp precision-curves --run runs/reproduce --steps 1000 --out runs/precision_curves

Trains the trajectory-guided policy (Stage I demos) and the kinematic-prior GRU world model (Stage II trials)
twice each, ``--precision fp32`` and ``bf16``, validating every ``--val-every`` steps on the same held-out
windows (in fp32), and plots validation and training loss against steps with the wall time of each run. The
policy also trains a third time as ``before``: fp32 with the tanh GELU, the training default when the policies
issue was filed, so one run measures the whole training-speed gain and shows the loss did not move. Runs that
finished are reused, so the command is cheap to rerun; ``--threads 1`` lets two runs train side by side on two
cores (compare wall times only between runs made under the same load).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["PrecisionCurvesArgs", "plot", "main"]


def _history(run: Path) -> list[dict]:
    path = run / "metrics.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.is_file() else []


# label -> (precision, policy GELU); the world model has no GELU and trains fp32 and bf16 only
VARIANTS = {"before": ("fp32", "tanh"), "fp32": ("fp32", "none"), "bf16": ("bf16", "none")}


def _train(kind: str, data: list[str], out: Path, precision: str, steps: int, val_every: int, threads: int | None,
           gelu: str = "none"):
    from dt_gym.training.loop import TrainConfig

    if (out / "train_summary.json").is_file():
        return
    tc = TrainConfig(steps=steps, batch_size=64, lr=3e-4 if kind == "policy" else 1e-3, val_every=val_every,
                     threads=threads, precision=precision)
    if kind == "policy":
        from dt_gym.training.train_policy import train_policy

        train_policy(data, out, train_config=tc, overwrite=True, gelu=gelu)
    else:
        from dt_gym.training.train_world_model import train_world_model

        train_world_model(data, out, "gru", "small", tc, overwrite=True, kinematic_prior=True)


def plot(histories: dict[str, dict[str, list[dict]]], path: Path) -> dict:
    """Draw ``histories[kind][label]`` (validation records of each run) into ``path``; returns each run's final and
    best validation loss, seconds and steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(histories), figsize=(5.5 * len(histories), 3.6), squeeze=False)
    summary = {}
    for ax, (kind, by_prec) in zip(axes[0], histories.items()):
        for prec, style in (("before", ":"), ("fp32", "-"), ("bf16", "--")):
            h = by_prec.get(prec) or []
            if not h:
                continue
            ax.plot([r["step"] for r in h], [r["val_loss"] for r in h], style, label=f"{prec} val")
            ax.plot([r["step"] for r in h], [r["train_loss"] for r in h], style, alpha=0.4, label=f"{prec} train")
            summary.setdefault(kind, {})[prec] = {"final_val_loss": h[-1]["val_loss"], "best_val_loss":
                                                  min(r["val_loss"] for r in h), "seconds": h[-1]["seconds"],
                                                  "steps": h[-1]["step"]}
        ax.set_title(f"{kind}: {' vs '.join(by_prec)} (same seed)")
        ax.set_xlabel("optimizer step")
        ax.set_ylabel("flow / regression loss")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return summary


@dataclass
class PrecisionCurvesArgs(ExperimentArgs):
    """Flags of ``dt-gym exp precision-curves``."""

    out: str = "runs/precision_curves"  # output directory: cells/, the training runs, precision_curves.json, .png
    run: str = "runs/reproduce"  # a dt-gym reproduce run (its data/ is used)
    steps: int = 1000  # optimizer steps per training run
    val_every: int = 100  # validate every this many steps
    models: tuple[str, ...] = ("policy", "world_model")  # what to train: policy and/or world_model

    def __post_init__(self):
        super().__post_init__()
        if set(self.models) - {"policy", "world_model"}:
            raise ValueError(f"models must be policy and/or world_model, got {self.models}")
        if self.steps < 1 or self.val_every < 1:
            raise ValueError("steps and val_every must be >= 1")


def main(argv: list[str] | None = None) -> int:
    args = parse_experiment_args(PrecisionCurvesArgs, argv, "dt-gym exp precision-curves", __doc__.split("\n")[0])
    data = Path(args.run) / "data"
    demos = sorted(str(f) for f in data.glob("demos_*.h5"))
    trials = sorted(str(f) for f in data.glob("wm_*.h5")) + demos
    if not demos:
        raise FileNotFoundError(f"{data} has no demos_*.h5 (run `dt-gym reproduce --data-only --out {args.run}`)")
    output = ExperimentOutput(args.out, "precision_curves")
    # one cell per training run: its validation history (the run directory itself resumes an interrupted run)
    store = output.store({"run": str(Path(args.run).resolve()), "steps": args.steps, "val_every": args.val_every})
    out = Path(args.out)
    runs = {kind: {label: out / f"{kind}_{label}" for label in VARIANTS if kind == "policy" or label != "before"}
            for kind in args.models}
    histories = {}
    for kind, by_label in runs.items():
        for label, run in by_label.items():
            def work(kind=kind, label=label, run=run):
                precision, gelu = VARIANTS[label]
                _train(kind, demos if kind == "policy" else trials, run, precision, args.steps, args.val_every,
                       args.threads or None, gelu)
                return {"history": _history(run)}, None

            cell = store.run(f"{kind}_{label}", work)
            if cell is not None:
                histories.setdefault(kind, {})[label] = cell["history"]
    summary = {}
    output.write(figure=lambda path: summary.update(plot(histories, path)))
    output.write(summary)
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="precision-curves"))
