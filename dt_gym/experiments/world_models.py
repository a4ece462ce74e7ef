"""World-model experiments on a ``dt-gym reproduce`` run: the architecture table and the data-scaling curve.

    python -m dt_gym.experiments.world_models architectures --run runs/reproduce --out docs/results/wm_arx
    python -m dt_gym.experiments.world_models scaling --run runs/reproduce --out docs/results/wm_scaling

``architectures`` trains the diffusion, one-shot transformer, cross-attention and pure GRU models (the paper's
rows) on exactly the run's Stage II data with the same step budget and seed as its shipped world model (a GRU
with the kinematic prior), then evaluates all of them and the analytical FK baseline on the held-out
interaction files (episodes never seen in training), like the paper's table.
``scaling`` retrains the GRU on growing subsets of the training episodes and reports held-out accuracy per
subset (how much interaction data a user needs).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dt_gym.cli_args import OneLineParser
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["architectures", "scaling", "main"]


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


def architectures(run: Path, out: Path, steps: int | None = None, windows: int = 4096) -> dict:
    from dt_gym.training.train_world_model import train_world_model

    train, heldout, summary = _run_files(run)
    models = ["fk"]
    for arch in ("diffusion", "transformer", "cross_attention", "gru"):
        ck = out / f"wm_{arch}"
        if not (ck / "train_summary.json").is_file():
            train_world_model(train, ck, arch, "small", _train_cfg(summary, steps), overwrite=True)  # unfinished
        models.append(str(ck))
    if (run / "world_model" / "model.safetensors").is_file():  # the run's own (kinematic-prior) model, if trained
        models.append(str(run / "world_model"))
    return _evaluate(models, heldout, windows, out)


def scaling(run: Path, out: Path, fractions=(0.125, 0.25, 0.5, 1.0), steps: int | None = None,
            windows: int = 4096) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dt_gym.training.train_world_model import train_world_model

    train, heldout, summary = _run_files(run)
    rows = []
    for frac in fractions:
        ck = out / f"gru_{frac:g}"
        if not (ck / "train_summary.json").is_file():
            from dt_gym.data.hdf5 import EpisodeFile

            total = sum(len(EpisodeFile(p)) for p in train)
            train_world_model(train, ck, "gru", "small", _train_cfg(summary, steps), overwrite=True,
                              max_episodes=max(1, int(round(frac * total * 0.9))))
        ts = json.loads((ck / "train_summary.json").read_text())
        table = _evaluate([str(ck)], heldout, windows, out / f"eval_{frac:g}")["summary"]["gru"]
        rows.append({"fraction": frac, "train_episodes": ts["data"]["train_episodes"],
                     "train_windows": ts["data"]["train_windows"], **table})
    fk = _evaluate(["fk"], heldout, windows, out / "eval_fk")["summary"]["fk"]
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
    (out / "data_scaling.md").write_text("\n".join(lines) + "\n")
    (out / "data_scaling.json").write_text(json.dumps({"rows": rows, "fk": fk}, indent=2))
    print("\n".join(lines))
    return {"rows": rows, "fk": fk, "best_ratio": float(fk["xyz_ade"] / np.min([r["xyz_ade"] for r in rows]))}


def main(argv: list[str] | None = None) -> int:
    p = OneLineParser(prog="dt-gym exp world-models", description=__doc__.split("\n")[0])
    p.add_argument("experiment", choices=["architectures", "scaling"])
    p.add_argument("--run", required=True, help="a dt-gym reproduce output directory")
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=int, default=None, help="training steps (default: the run's world-model budget)")
    p.add_argument("--windows", type=int, default=4096)
    args = p.parse_args(argv)
    if args.experiment == "architectures":
        architectures(Path(args.run), Path(args.out), args.steps, args.windows)
    else:
        scaling(Path(args.run), Path(args.out), steps=args.steps, windows=args.windows)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="world-models"))
