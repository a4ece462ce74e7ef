"""Train the same-state verifier on counterfactual candidate labels (``dt-gym train-verifier``).

    dt-gym train-verifier --labels runs/labels/open_drawer_train --val-labels runs/labels/open_drawer_val \\
        --world-model CKPT/world_model --out runs/verifier

Labels are the cell stores :mod:`dt_gym.experiments.candidate_labels` writes (one cell per episode, each
decision's observation, candidates and ``(N, R)`` outcomes). The world model is frozen: every decision's
observation is encoded once and every candidate's trajectory predicted once, then only the small
:class:`~dt_gym.models.world_models.verifier.VerifierHead` trains, with a within-decision ranking loss. Writes
``verifier.safetensors`` and ``verifier.json`` (its size, the world model it reads, the training settings and the
validation metrics: within-state pairwise accuracy, top-1 estimated success against the proposal, a random
candidate and the split-sample ceiling).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from dt_gym.cli_args import positive_int

__all__ = ["VerifierTrainConfig", "load_decisions", "decision_features", "train_verifier", "evaluate_scores",
           "add_arguments", "run"]


@dataclass
class VerifierTrainConfig:
    steps: int = 2000
    batch_decisions: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-2
    width: int = 256
    depth: int = 2
    dropout: float = 0.1
    loss: str = "listwise"  # listwise | pairwise
    min_gap: float = 0.5  # pairwise loss and accuracy: pairs whose p_hat differs by at least this
    decisions_at: tuple[int, ...] = ()  # only decisions at these steps (empty: all)
    seed: int = 0

    def __post_init__(self):
        from dt_gym.config_checks import check_numbers, check_range

        check_numbers(self)
        for name in ("steps", "batch_decisions", "width", "depth"):
            check_range(self, name, 1)
        check_range(self, "lr", 0, low_open=True)
        check_range(self, "dropout", 0, 1, high_open=True)
        if self.loss not in ("listwise", "pairwise"):
            raise ValueError(f"VerifierTrainConfig.loss must be 'listwise' or 'pairwise', got {self.loss!r}")
        self.decisions_at = tuple(int(t) for t in self.decisions_at)


def load_decisions(stores: list[str | Path], decisions_at: tuple[int, ...] = ()) -> dict[str, np.ndarray]:
    """Every labelled decision of the cell stores, stacked: observations, candidates, ``p_hat`` ``(D, N)``."""
    from dt_gym.experiments.cell_store import CellStore

    parts = []
    for directory in stores:
        meta = Path(directory) / "store.json"
        if not meta.is_file():
            raise FileNotFoundError(f"{directory}: no candidate labels here (no store.json; run dt-gym exp "
                                    f"label-candidates --out {directory})")
        store = CellStore(directory, json.loads(meta.read_text())["settings"])
        for key in store.keys():
            a = store.arrays(key)
            if a:
                parts.append(a)
    if not parts:
        raise ValueError(f"{stores}: no labelled decisions yet")
    names = set.intersection(*(set(p) for p in parts))
    out = {k: np.concatenate([p[k] for p in parts]) for k in names}
    if decisions_at:
        keep = np.isin(out["t"], decisions_at)
        out = {k: v[keep] for k, v in out.items()}
    out["p_hat"] = out["outcomes"].mean(-1).astype(np.float32)
    return out


@torch.no_grad()
def decision_features(world_model, data: dict, batch: int = 64) -> torch.Tensor:
    """``(D, N, F)`` verifier inputs of every decision, from the frozen world model (encoded and predicted once)."""
    from dt_gym.models.world_models.verifier import verifier_features

    views = world_model.embodiment.image_keys
    feats = []
    for i in range(0, len(data["candidates"]), batch):
        obs = {v: torch.as_tensor(data[f"obs_{v}"][i:i + batch]) for v in views}
        obs["state"] = torch.as_tensor(data["state"][i:i + batch])
        ctx = world_model.encode(obs)
        cand = torch.as_tensor(data["candidates"][i:i + batch], dtype=torch.float32)
        pred = world_model.rollout(ctx, cand)
        B, N = cand.shape[:2]
        a_n = world_model.normalizer.normalize("actions", cand.reshape(B * N, *cand.shape[2:])).reshape(cand.shape)
        feats.append(verifier_features(ctx.vector.float(), a_n, pred.float(), ctx.ee_pose.float()))
    return torch.cat(feats)


def evaluate_scores(scores: torch.Tensor, data: dict, min_gap: float = 0.5) -> dict:
    """Offline metrics of ``(D, N)`` scores on labelled decisions (candidate 0 is the proposal)."""
    from dt_gym.evaluation.headroom_stats import decision_stats
    from dt_gym.models.world_models.verifier import pairwise_accuracy, top1_success

    p = torch.as_tensor(data["p_hat"])
    acc, pairs = pairwise_accuracy(scores, p, min_gap)
    stats = [decision_stats(o) for o in data["outcomes"]]
    return {"decisions": int(len(p)), "pairwise_accuracy": acc, "pairs": pairs, "top1": top1_success(scores, p),
            "proposal": float(p[:, 0].mean()), "random": float(np.mean([s["random"] for s in stats])),
            "split_ceiling": float(np.mean([s["split_ceiling"] for s in stats])) if data["outcomes"].shape[-1] > 1
            else float("nan")}


def train_verifier(world_model_dir: str | Path, labels: list[str | Path], out: str | Path,
                   val_labels: list[str | Path] | None = None, config: VerifierTrainConfig | None = None,
                   progress: bool = True) -> dict:
    """Train a :class:`VerifierHead` for the world model at ``world_model_dir`` and save it to ``out``; returns
    the summary written to ``out/verifier.json``."""
    from tqdm.auto import tqdm

    from dt_gym.models.world_models import load_world_model
    from dt_gym.models.world_models.verifier import VerifierHead, ranking_loss, save_verifier, world_model_digest

    cfg = config or VerifierTrainConfig()
    torch.manual_seed(cfg.seed)
    wm = load_world_model(world_model_dir).eval()
    train = load_decisions(labels, cfg.decisions_at)
    val = load_decisions(val_labels, cfg.decisions_at) if val_labels else None
    x = decision_features(wm, train)
    p = torch.as_tensor(train["p_hat"])
    xv = decision_features(wm, val) if val is not None else None
    head = VerifierHead(x.shape[-1], cfg.width, cfg.depth, cfg.dropout)
    opt = torch.optim.AdamW(head.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    history, best, best_state = [], -1.0, None
    for step in tqdm(range(1, cfg.steps + 1), desc="train verifier", disable=not progress):
        head.train()
        idx = torch.randint(0, len(x), (min(cfg.batch_decisions, len(x)),), generator=gen)
        loss = ranking_loss(head(x[idx]), p[idx], cfg.loss, cfg.min_gap)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % max(1, cfg.steps // 20) == 0 or step == cfg.steps:
            head.eval()
            with torch.no_grad():
                rec = {"step": step, "loss": float(loss)}
                if xv is not None:
                    m = evaluate_scores(head(xv), val, cfg.min_gap)
                    rec.update(val_top1=m["top1"], val_pairwise_accuracy=m["pairwise_accuracy"])
                    if m["top1"] > best:  # checkpoint selection on validation decisions
                        best, best_state = m["top1"], {k: v.clone() for k, v in head.state_dict().items()}
            history.append(rec)
    if best_state is not None:
        head.load_state_dict(best_state)
    head.eval()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with torch.no_grad():
        metrics = {"train": evaluate_scores(head(x), train, cfg.min_gap)}
        if xv is not None:
            metrics["val"] = evaluate_scores(head(xv), val, cfg.min_gap)
    summary = {"kind": "candidate_verifier", "in_dim": head.in_dim, "width": cfg.width, "depth": cfg.depth,
               "dropout": cfg.dropout, "world_model": str(world_model_dir),
               "world_model_digest": world_model_digest(world_model_dir), "train_config": asdict(cfg),
               "labels": [str(s) for s in labels], "val_labels": [str(s) for s in val_labels or []],
               "metrics": metrics, "history": history}
    save_verifier(head, out, summary)
    return summary


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--labels", nargs="+", required=True, help="candidate-label directories to train on")
    p.add_argument("--val-labels", nargs="+", default=None, help="candidate-label directories to validate on")
    p.add_argument("--world-model", default=None, help="world-model checkpoint (default: the shipped one)")
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=positive_int, default=2000)
    p.add_argument("--loss", default="listwise", choices=["listwise", "pairwise"])
    p.add_argument("--decisions-at", type=int, nargs="*", default=[], help="only decisions at these steps")
    p.add_argument("--threads", type=positive_int, default=None)


def run(args: argparse.Namespace) -> int:
    from dt_gym.bundle import resolve_bundle

    if args.threads:
        torch.set_num_threads(args.threads)
    wm = args.world_model or resolve_bundle().require("world_model", "train-verifier")
    s = train_verifier(wm, args.labels, args.out, args.val_labels,
                       VerifierTrainConfig(steps=args.steps, loss=args.loss, decisions_at=tuple(args.decisions_at)))
    for split, m in s["metrics"].items():
        print(f"{split}: {m['decisions']} decisions, pairwise accuracy {m['pairwise_accuracy']:.3f} ({m['pairs']} "
              f"pairs), top-1 {m['top1']:.3f} vs proposal {m['proposal']:.3f}, random {m['random']:.3f}, "
              f"split-sample ceiling {m['split_ceiling']:.3f}")
    return 0
