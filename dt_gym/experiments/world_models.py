"""World-model experiments on a ``dt-gym reproduce`` run: the architecture table and the data-scaling curve.

    dt-gym exp world-models architectures --run runs/reproduce --out docs/results/wm_arx
    dt-gym exp world-models scaling --run runs/reproduce --out docs/results/wm_scaling

``architectures`` trains the diffusion, one-shot transformer, cross-attention and pure GRU models (the paper's
rows) on exactly the run's Stage II data with the same step budget and seed as its shipped world model (a GRU
with the kinematic prior), then evaluates all of them and the analytical FK baseline on the held-out
interaction files (episodes never seen in training), like the paper's table.
``scaling`` retrains the GRU on growing subsets of the training episodes and reports held-out accuracy per
subset (how much interaction data a user needs). Each training run, evaluation and fraction is a resumable cell
in ``OUT/cells/``.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, args_from_namespace, experiment_parser
from dt_gym.experiments.registry import run_experiment_main
from dt_gym.safe_io import atomic_write_text

__all__ = ["WorldModelsArgs", "architectures", "scaling", "main"]


def _run_files(run: Path) -> tuple[list[str], list[str], dict]:
    summary = json.loads((run / "reproduce_summary.json").read_text())
    return summary["wm_data"] + summary["demos"], summary["heldout"], summary


def _train_cfg(summary: dict, steps: int | None):
    from dt_gym.training.loop import TrainConfig

    sc = summary["scale"]
    return TrainConfig(steps=steps or sc["wm_steps"], batch_size=sc["wm_batch"], lr=1e-3, val_every=sc["val_every"],
                       patience=4)


def _evaluate(models: list[str], heldout: list[str], windows: int, out: Path) -> dict:
    from dt_gym.evaluation.world_model_accuracy import add_arguments, run

    p = argparse.ArgumentParser()
    add_arguments(p)
    run(p.parse_args(["--data", *heldout, "--models", *models, "--windows", str(windows), "--out", str(out)]))
    return json.loads((out / "table.json").read_text())


def architectures(run: Path, out: Path, steps: int | None = None, windows: int = 4096, store=None) -> dict:
    """Train each architecture on the run's Stage II data and evaluate all with FK on its held-out files; with a
    :class:`~dt_gym.experiments.cell_store.CellStore`, each training run and the evaluation are cells."""
    from dt_gym.training.train_world_model import train_world_model

    train, heldout, summary = _run_files(run)
    models = ["fk"]
    for arch in ("diffusion", "transformer", "cross_attention", "gru"):
        ck = out / f"wm_{arch}"

        def work(arch=arch, ck=ck):
            if not (ck / "train_summary.json").is_file():  # an unfinished run starts over
                train_world_model(train, ck, arch, "small", _train_cfg(summary, steps), overwrite=True)
            return json.loads((ck / "train_summary.json").read_text()), None

        _cell(store, f"train_{arch}", work)
        models.append(str(ck))
    if (run / "world_model" / "model.safetensors").is_file():  # the run's own (kinematic-prior) model, if trained
        models.append(str(run / "world_model"))
    return _cell(store, "evaluation", lambda: (_evaluate(models, heldout, windows, out), None))


def _cell(store, key: str, work):
    """``work()``'s record, through ``store`` when there is one."""
    return work()[0] if store is None else store.run(key, work)


def scaling(run: Path, out: Path, fractions=(0.125, 0.25, 0.5, 1.0), steps: int | None = None,
            windows: int = 4096, store=None) -> dict:
    """Retrain the GRU on growing fractions of the training episodes and evaluate each on the held-out files;
    with a store, each fraction (training + evaluation) and the FK row are cells."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dt_gym.training.train_world_model import train_world_model

    train, heldout, summary = _run_files(run)
    rows = []
    for frac in fractions:
        ck = out / f"gru_{frac:g}"

        def work(frac=frac, ck=ck):
            if not (ck / "train_summary.json").is_file():
                from dt_gym.data.hdf5 import EpisodeFile

                total = sum(len(EpisodeFile(p)) for p in train)
                train_world_model(train, ck, "gru", "small", _train_cfg(summary, steps), overwrite=True,
                                  max_episodes=max(1, int(round(frac * total * 0.9))))
            ts = json.loads((ck / "train_summary.json").read_text())
            table = _evaluate([str(ck)], heldout, windows, out / f"eval_{frac:g}")["summary"]["gru"]
            return {"fraction": frac, "train_episodes": ts["data"]["train_episodes"],
                    "train_windows": ts["data"]["train_windows"], **table}, None

        rows.append(_cell(store, f"fraction_{frac:g}", work))
    fk = _cell(store, "fk", lambda: (_evaluate(["fk"], heldout, windows, out / "eval_fk")["summary"]["fk"], None))
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    x = [r["train_episodes"] for r in rows]
    for ax, key, lab in ((axes[0], "xyz_ade", "xyz ADE (m)"), (axes[1], "angular_ade", "angular ADE (deg)")):
        ax.plot(x, [r[key] for r in rows], "o-", label="GRU world model")
        ax.axhline(fk[key], color="k", ls="--", label="analytical FK")
        ax.set_xscale("log")
        ax.set_xlabel("training episodes (interaction trials)")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle("Held-out accuracy vs amount of Stage II data")
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "data_scaling.png", dpi=120)
    lines = ["| training episodes | training windows | xyz ADE (m) | xyz FDE (m) | angular ADE (deg) |",
             "|---|---|---|---|---|"]
    lines += [f"| {r['train_episodes']} | {r['train_windows']} | {r['xyz_ade']:.4f} | {r['xyz_fde']:.4f} | "
              f"{r['angular_ade']:.2f} |" for r in rows]
    lines.append(f"| FK (no data) | - | {fk['xyz_ade']:.4f} | {fk['xyz_fde']:.4f} | {fk['angular_ade']:.2f} |")
    atomic_write_text(out / "data_scaling.md", "\n".join(lines) + "\n")
    atomic_write_text(out / "data_scaling.json", json.dumps({"rows": rows, "fk": fk}, indent=2))
    print("\n".join(lines))
    return {"rows": rows, "fk": fk, "best_ratio": float(fk["xyz_ade"] / np.min([r["xyz_ade"] for r in rows]))}


@dataclass
class WorldModelsArgs(ExperimentArgs):
    """Flags of ``dt-gym exp world-models {architectures,scaling}``."""

    out: str = "runs/world_models"  # output directory: cells/, the trained models, the tables
    run: str = ""  # a dt-gym reproduce output directory (required)
    steps: int = 0  # training steps (0: the run's world-model budget)
    windows: int = 4096  # held-out windows evaluated

    def __post_init__(self):
        super().__post_init__()
        if not self.run:
            raise ValueError("--run names a dt-gym reproduce output directory")
        if self.steps < 0 or self.windows < 1:
            raise ValueError("steps must be >= 0 and windows >= 1")


def main(argv: list[str] | None = None) -> int:
    parser = experiment_parser(WorldModelsArgs, "dt-gym exp world-models", __doc__.split("\n")[0])
    parser.add_argument("experiment", choices=["architectures", "scaling"])
    ns = parser.parse_args(argv)
    args = args_from_namespace(parser, ns, WorldModelsArgs)
    run, out = Path(args.run), Path(args.out)
    if not (run / "reproduce_summary.json").is_file():
        raise FileNotFoundError(f"{run / 'reproduce_summary.json'}: not found (--run names a dt-gym reproduce run)")
    # the trained models keep their own train_summary.json; the cells record what each step produced
    store = ExperimentOutput(out, "world_models").store(
        {"experiment": ns.experiment, "run": str(run.resolve()), "steps": args.steps, "windows": args.windows})
    if ns.experiment == "architectures":
        architectures(run, out, args.steps or None, args.windows, store=store)
    else:
        scaling(run, out, steps=args.steps or None, windows=args.windows, store=store)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="world-models"))
