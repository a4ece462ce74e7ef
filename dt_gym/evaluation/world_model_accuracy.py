"""The world-model accuracy table (``dt-gym eval-wm``): FK and learned models on held-out windows.

    dt-gym eval-wm --data wm_heldout.h5 --models fk runs/wm_diffusion runs/wm_transformer \\
                   runs/wm_cross_attention runs/wm_gru --windows 4096 --out runs/wm_table

Every model predicts the executed trajectory of each recorded chunk from the window's observation (one
candidate per window); errors are computed after unit-normalizing and sign-aligning predicted quaternions with
the ground truth (paper, "World-Model Architecture Ablation"). Windows come from episodes of the held-out file
only, so none was seen in training. Writes ``table.md``, ``table.json`` and ``trajectories.png``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from dt_gym.cli_args import nonnegative_int, output_dir, positive_int
from dt_gym.evaluation.trajectory_metrics import METRIC_NAMES, trajectory_errors

__all__ = ["add_arguments", "run", "evaluate_models", "load_predictor", "heldout_windows", "markdown_table",
           "ranking_auc", "value_ranking"]

ROW_ORDER = ("fk", "diffusion", "transformer", "cross_attention", "gru", "gru_prior")
ROW_LABELS = {"fk": "Analytical FK (open-loop)", "diffusion": "Diffusion", "transformer": "One-shot Transformer",
              "cross_attention": "Cross Attention", "gru": "GRU (the paper's DT world model)",
              "gru_prior": "GRU + kinematic prior (dt_gym default)"}


def heldout_windows(paths: list[str], horizon: int = 16, max_windows: int | None = 4096, seed: int = 0,
                    command: str = "eval-wm"):
    """A window dataset over every episode of ``paths`` (evaluation data), subsampled to ``max_windows``."""
    from dt_gym.data.windows import WindowDataset
    from dt_gym.training.datasets import read_episodes

    if max_windows is not None and (isinstance(max_windows, bool) or not isinstance(max_windows, int)
                                    or max_windows < 1):
        raise ValueError(f"{command}: the number of windows must be an int >= 1 (or None: all), got {max_windows!r}")
    episodes = [ep for p in paths for ep in read_episodes(p)]
    ds = WindowDataset(episodes, horizon)
    idx = np.arange(len(ds))
    if max_windows is not None and len(ds) > max_windows:
        idx = np.sort(np.random.default_rng(seed).choice(len(ds), max_windows, replace=False))
    elif max_windows is not None and len(ds) < max_windows:
        print(f"{command}: only {len(ds)} held-out windows available (asked for {max_windows})")
    return ds, idx, len(episodes)


def load_predictor(spec: str, embodiment, horizon: int = 16):
    """``"fk"`` or a world-model checkpoint directory -> (row name: the arch, ``_prior`` for a kinematic prior;
    model)."""
    if spec == "fk":
        from dt_gym.models.world_models.fk import AnalyticalFKConfig, AnalyticalFKModel

        return "fk", AnalyticalFKModel(AnalyticalFKConfig(embodiment=embodiment.name, horizon=horizon), embodiment)
    from dt_gym.models.world_models import load_world_model

    model = load_world_model(spec, embodiment=embodiment).eval()
    return model.config.arch + ("_prior" if model.config.kinematic_prior else ""), model


def _batches(ds, idx: np.ndarray, batch_size: int, keys: tuple[str, ...], progress: str | None = None):
    """``(items, batch)`` over the windows ``idx``: the raw items and ``{key: stacked tensor}`` of the camera views
    and ``keys``."""
    for s in tqdm(range(0, len(idx), batch_size), desc=progress, disable=progress is None):
        items = [ds[int(i)] for i in idx[s:s + batch_size]]
        yield items, {k: torch.stack([it[k] for it in items]) for k in (*(ds.views or ()), *keys)}


@torch.no_grad()
def evaluate_models(models: dict, ds, idx: np.ndarray, batch_size: int = 128, progress: bool = True):
    """Per-window errors ``{name: {metric: (n,)}}`` and the predictions ``{name: (n, H, 7)}``."""
    errors, preds = {}, {}
    for name, model in models.items():
        per = {m: [] for m in METRIC_NAMES}
        out = []
        for _, batch in _batches(ds, idx, batch_size, ("state", "actions", "trajectory"),
                                 f"eval-wm {name}" if progress else None):
            pred = model.predict(batch, batch["actions"])
            for m, v in trajectory_errors(pred.double(), batch["trajectory"].double()).items():
                per[m].append(v.numpy())
            out.append(pred.numpy())
        errors[name] = {m: np.concatenate(v) for m, v in per.items()}
        preds[name] = np.concatenate(out)
    return errors, preds, ds.window_arrays()[2][idx]


def ranking_auc(scores, labels) -> float:
    """Probability that a random positive scores above a random negative (ties count half): the ROC AUC by the
    Mann-Whitney statistic. NaN when either class is empty.

    Example:
        >>> ranking_auc([0.9, 0.8, 0.3, 0.1], [True, False, True, False])
        0.75
    """
    s, y = np.asarray(scores, np.float64), np.asarray(labels, bool)
    if s.shape != y.shape or s.ndim != 1:
        raise ValueError(f"ranking_auc: scores {s.shape} and labels {y.shape} must be matching 1-D arrays")
    pos, neg = s[y], s[~y]
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    greater = (pos[:, None] > neg[None, :]).sum() + 0.5 * (pos[:, None] == neg[None, :]).sum()
    return float(greater / (len(pos) * len(neg)))


@torch.no_grad()
def value_ranking(model, ds, idx: np.ndarray, batch_size: int = 128) -> dict:
    """How well a value head ranks held-out chunks: AUC of its success-to-go estimate against "the episode
    succeeds after this window starts" (each window's own recorded chunk), the mean estimate per class, and the
    base rate."""
    values, labels = [], []
    for items, batch in _batches(ds, idx, batch_size, ("state", "actions")):
        values.append(model.value(model.encode(batch), batch["actions"][:, None])[:, 0].float().numpy())
        labels.append(np.array([it["steps_to_success"] >= 0 for it in items]))
    v, y = np.concatenate(values), np.concatenate(labels)
    return {"auc": ranking_auc(v, y), "windows": int(len(v)), "positive_rate": float(y.mean()),
            "mean_value_success": float(v[y].mean()) if y.any() else float("nan"),
            "mean_value_failure": float(v[~y].mean()) if (~y).any() else float("nan")}


def markdown_table(summary: dict) -> str:
    lines = ["| Model | xyz ADE (m) | xyz FDE (m) | Angular ADE (deg) | Geodesic ADE | params |",
             "|---|---|---|---|---|---|"]
    for name in [n for n in ROW_ORDER if n in summary] + [n for n in summary if n not in ROW_ORDER]:
        s = summary[name]
        lines.append(f"| {ROW_LABELS.get(name, name)} | {s['xyz_ade']:.4f} | {s['xyz_fde']:.4f} | "
                     f"{s['angular_ade']:.2f} | {s['geodesic_ade']:.4f} | {s['num_parameters']:,} |")
    return "\n".join(lines)


def _plot(path: Path, preds: dict, targets: np.ndarray, n: int = 4, seed: int = 0) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pick = np.random.default_rng(seed).choice(len(targets), min(n, len(targets)), replace=False)
    fig, axes = plt.subplots(2, len(pick), figsize=(3.2 * len(pick), 6), squeeze=False)
    for col, k in enumerate(pick):
        for row, (i, j, lab) in enumerate([(0, 1, "y"), (0, 2, "z")]):
            ax = axes[row, col]
            ax.plot(targets[k, :, i], targets[k, :, j], "k-o", ms=3, lw=2, label="executed")
            for name, p in preds.items():
                ax.plot(p[k, :, i], p[k, :, j], "-", lw=1.2, label=ROW_LABELS.get(name, name))
            ax.set_xlabel("x in B_t (m)")
            ax.set_ylabel(f"{lab} in B_t (m)")
            ax.set_aspect("equal", adjustable="datalim")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Predicted vs executed EE trajectories (held-out windows)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", nargs="+", required=True, help="held-out episode files (never used in training)")
    p.add_argument("--models", nargs="+", required=True, help="'fk' and/or world-model checkpoint directories")
    p.add_argument("--windows", type=positive_int, default=4096, help="held-out windows to evaluate (random subset)")
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.add_argument("--out", type=output_dir, required=True,
                   help="output directory (table.md, table.json, trajectories.png)")


def run(args: argparse.Namespace) -> int:
    from dt_gym.data.hdf5 import file_embodiment

    emb = file_embodiment(Path(args.data[0]))
    ds, idx, n_eps = heldout_windows(args.data, max_windows=args.windows, seed=args.seed)
    models = {}
    for spec in args.models:  # two checkpoints of one architecture get their paths as names, not one row
        name, model = load_predictor(spec, emb)
        if name in models or any(n.startswith(name + " (") for n in models):
            name = f"{name} ({spec})"
        models[name] = model
    errors, preds, targets = evaluate_models(models, ds, idx)
    summary = {name: {**{m: float(v.mean()) for m, v in e.items()},
                      **{f"{m}_median": float(np.median(v)) for m, v in e.items()},
                      "num_parameters": int(models[name].num_parameters()), "windows": int(len(idx))}
               for name, e in errors.items()}
    values = {name: value_ranking(m, ds, idx) for name, m in models.items() if getattr(m, "has_value_head", False)}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"data": args.data, "episodes": n_eps, "windows": int(len(idx)), "models": args.models}
    (out / "table.json").write_text(json.dumps({"meta": meta, "summary": summary, "value_ranking": values}, indent=2))
    md = markdown_table(summary)
    for name, v in values.items():
        md += (f"\n\nValue head of {ROW_LABELS.get(name, name)}: AUC {v['auc']:.3f} over {v['windows']} held-out "
               f"windows ({100 * v['positive_rate']:.0f}% from episodes that succeed later; mean estimate "
               f"{v['mean_value_success']:.3f} there vs {v['mean_value_failure']:.3f} on failures)")
    (out / "table.md").write_text(md + f"\n\n{len(idx)} held-out windows from {n_eps} episodes.\n")
    _plot(out / "trajectories.png", preds, targets)
    print(md)
    for gru in ("gru", "gru_prior"):
        if "fk" in summary and gru in summary:
            print(f"FK / {gru} xyz ADE ratio: {summary['fk']['xyz_ade'] / summary[gru]['xyz_ade']:.1f}x "
                  f"(paper: 0.241 / 0.028 = 8.6x)")
    return 0
