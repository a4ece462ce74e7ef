"""Train the same-state verifier on counterfactual candidate labels (``dt-gym train-verifier``).

    dt-gym train-verifier --labels runs/labels/open_drawer_train --val-labels runs/labels/open_drawer_val \\
        --world-model CKPT/world_model --out runs/verifier

Labels are the cell stores :mod:`dt_gym.experiments.candidate_labels` writes (one cell per episode, each
decision's observation, candidates and ``(N, R)`` outcomes). The world model is frozen: every decision's
observation is encoded once and every candidate's trajectory predicted once, then only small
:class:`~dt_gym.models.world_models.verifier.VerifierHead` heads train, with a within-decision ranking loss, as
the members of a :class:`~dt_gym.models.world_models.verifier.VerifierEnsemble`. Writes ``verifier.safetensors`` and
``verifier.json`` (its size, the world model it reads, the training settings, ``w_verifier_matched`` and the
metrics: within-state pairwise accuracy, top-1 estimated success against the proposal, a random candidate and the
split-sample ceiling).

Each member's checkpoint (the evaluation step with the best top-1) is chosen on a slice of the *training* label
episodes held out from its fitting (``select_fraction``), never on ``--val-labels``: those are only reported, so
their metrics are an honest estimate.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from dt_gym.cli_args import positive_int

__all__ = ["VerifierTrainConfig", "load_decisions", "split_episodes", "decision_features", "fit_verifier",
           "train_verifier", "matched_weight", "evaluate_scores", "add_arguments", "run"]


TARGETS = ("success", "expert_trajectory", "expert_action")


@dataclass
class VerifierTrainConfig:
    steps: int = 2000  # optimizer steps
    batch_decisions: int = 32  # decisions (each with all its candidates) per step
    lr: float = 1e-3  # AdamW learning rate
    weight_decay: float = 1e-2  # AdamW weight decay
    width: int = 256  # hidden width of the head's MLP
    depth: int = 2  # hidden layers of the head's MLP
    dropout: float = 0.1  # dropout on the head's input features
    loss: str = "listwise"  # listwise | pairwise
    min_gap: float = 0.5  # pairwise loss and accuracy: pairs whose p_hat differs by at least this
    decisions_at: tuple[int, ...] = ()  # only decisions at these steps (empty: all)
    select_fraction: float = 0.2  # training episodes held out to choose the checkpoint (0: the last step)
    members: int = 3  # ensemble members (seeds seed, seed + 1, ...: own initialisation, batches, selection split)
    # success: the counterfactual outcomes (label-candidates); expert_trajectory / expert_action: the distance to
    # the scripted expert's chunk (label-references), as the target exp((s - max s) / reference_temperature)
    target: str = "success"
    reference_temperature: float = 0.01  # metres for expert_trajectory, standardized action units for expert_action
    seed: int = 0  # initialisation, batches and the selection split

    def __post_init__(self):
        from dt_gym.config_checks import check_numbers, check_range

        check_numbers(self)
        for name in ("steps", "batch_decisions", "width", "depth", "members"):
            check_range(self, name, 1)
        check_range(self, "lr", 0, low_open=True)
        check_range(self, "dropout", 0, 1, high_open=True)
        check_range(self, "select_fraction", 0, 1, high_open=True)
        check_range(self, "reference_temperature", 0, low_open=True)
        if self.target not in TARGETS:
            raise ValueError(f"VerifierTrainConfig.target must be one of {', '.join(TARGETS)}, got {self.target!r}")
        if self.loss not in ("listwise", "pairwise"):
            raise ValueError(f"VerifierTrainConfig.loss must be 'listwise' or 'pairwise', got {self.loss!r}")
        self.decisions_at = tuple(int(t) for t in self.decisions_at)


def load_decisions(stores: list[str | Path], decisions_at: tuple[int, ...] = (), target: str = "success",
                   temperature: float = 0.01) -> dict[str, np.ndarray]:
    """Every labelled decision of the cell stores, stacked: observations, candidates and the ``(D, N)`` target
    ``p_hat``: the estimated success (``target="success"``, from the outcomes) or ``exp((s - max s) / T)`` of an
    expert-distance score ``s`` (``"expert_trajectory"`` / ``"expert_action"``, reference labels)."""
    from dt_gym.experiments.cell_store import CellStore

    parts, episode = [], 0
    for directory in stores:
        meta = Path(directory) / "store.json"
        if not meta.is_file():
            raise FileNotFoundError(f"{directory}: no candidate labels here (no store.json; run dt-gym exp "
                                    f"label-candidates --out {directory})")
        store = CellStore(directory, json.loads(meta.read_text())["settings"])
        for key in store.keys():
            a = store.arrays(key)
            if a:
                parts.append({**a, "episode": np.full(len(a["candidates"]), episode, np.int64)})
                episode += 1
    if not parts:
        raise ValueError(f"{stores}: no labelled decisions yet")
    names = set.intersection(*(set(p) for p in parts))
    out = {k: np.concatenate([p[k] for p in parts]) for k in names}
    if decisions_at:
        keep = np.isin(out["t"], decisions_at)
        out = {k: v[keep] for k, v in out.items()}
    if target == "success":
        if "outcomes" not in out:
            raise ValueError(f"{stores}: no outcomes (reference labels?); train on them with --target "
                             f"expert_trajectory or expert_action")
        out["p_hat"] = out["outcomes"].mean(-1).astype(np.float32)
    else:
        if f"ref_{target}" not in out:
            raise ValueError(f"{stores}: no {target} scores (made by dt-gym exp label-references)")
        s = out[f"ref_{target}"].astype(np.float64)
        out["p_hat"] = np.exp((s - s.max(1, keepdims=True)) / temperature).astype(np.float32)
    return out


def split_episodes(data: dict, fraction: float, seed: int = 0) -> tuple[dict, dict | None]:
    """``(fit, select)``: ``data``'s decisions split by episode (a decision's candidates share its episode's
    state, so a split inside an episode would leak); ``select`` holds ``round(fraction * episodes)`` episodes
    (at least one when ``fraction > 0`` and there are two or more), ``None`` when empty."""
    episodes = np.unique(data["episode"])
    k = int(round(fraction * len(episodes)))
    if fraction > 0 and len(episodes) >= 2:
        k = min(max(k, 1), len(episodes) - 1)
    else:
        k = 0
    if k == 0:
        return data, None
    held = np.random.default_rng(seed).choice(episodes, k, replace=False)
    sel = np.isin(data["episode"], held)
    return {n: v[~sel] for n, v in data.items()}, {n: v[sel] for n, v in data.items()}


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
    out = {"decisions": int(len(p)), "pairwise_accuracy": acc, "pairs": pairs, "top1": top1_success(scores, p),
           "proposal": float(p[:, 0].mean()), "random": float(p[:, 1:].mean()), "split_ceiling": float("nan")}
    if "outcomes" in data and data["outcomes"].shape[-1] > 1:  # reference labels have no continuations
        stats = [decision_stats(o) for o in data["outcomes"]]
        out.update(random=float(np.mean([s["random"] for s in stats])),
                   split_ceiling=float(np.mean([s["split_ceiling"] for s in stats])))
    return out


def fit_verifier(x: torch.Tensor, p: torch.Tensor, cfg: VerifierTrainConfig, select: tuple | None = None,
                 progress: bool = True):
    """Train a :class:`VerifierHead` on ``(D, N, F)`` features and ``(D, N)`` estimated success; ``select``:
    ``(features, data)`` of held-out training decisions whose top-1 picks the checkpoint (else the last step).
    Returns ``(head in eval mode, history)``."""
    from tqdm.auto import tqdm

    from dt_gym.models.world_models.verifier import VerifierHead, ranking_loss

    torch.manual_seed(cfg.seed)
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
            rec = {"step": step, "loss": float(loss.detach())}
            if select is not None:
                head.eval()
                with torch.no_grad():
                    m = evaluate_scores(head(select[0]), select[1], cfg.min_gap)
                rec.update(select_top1=m["top1"], select_pairwise_accuracy=m["pairwise_accuracy"])
                if m["top1"] > best:
                    best, best_state = m["top1"], {k: v.clone() for k, v in head.state_dict().items()}
            history.append(rec)
    if best_state is not None:
        head.load_state_dict(best_state)
    return head.eval(), history


def train_verifier(world_model_dir: str | Path, labels: list[str | Path], out: str | Path,
                   val_labels: list[str | Path] | None = None, config: VerifierTrainConfig | None = None,
                   progress: bool = True) -> dict:
    """Train a :class:`~dt_gym.models.world_models.verifier.VerifierEnsemble` of ``config.members`` heads for the
    world model at ``world_model_dir`` and save it to ``out``; returns the summary written to
    ``out/verifier.json`` (the ensemble's metrics on the training and the validation decisions, each member's on
    its selection split, and ``w_verifier_matched``)."""
    from dt_gym.models.world_models import load_world_model
    from dt_gym.models.world_models.verifier import VerifierEnsemble, save_verifier, world_model_digest

    cfg = config or VerifierTrainConfig()
    wm = load_world_model(world_model_dir).eval()
    train = load_decisions(labels, cfg.decisions_at, cfg.target, cfg.reference_temperature)
    val = load_decisions(val_labels, cfg.decisions_at) if val_labels else None  # judged by success, always
    x = decision_features(wm, train)
    xv = decision_features(wm, val) if val is not None else None
    members, history, select_metrics = [], [], []
    for k in range(cfg.members):
        mcfg = dataclasses.replace(cfg, seed=cfg.seed + k)
        fit, sel = split_episodes(train, cfg.select_fraction, mcfg.seed)
        in_fit = ~np.isin(train["episode"], sel["episode"]) if sel is not None else np.ones(len(x), bool)
        head, h = fit_verifier(x[in_fit], torch.as_tensor(fit["p_hat"]), mcfg,
                               (x[~in_fit], sel) if sel is not None else None, progress)
        members.append(head)
        history.append(h)
        if sel is not None:
            with torch.no_grad():
                select_metrics.append(evaluate_scores(head(x[~in_fit]), sel, cfg.min_gap))
    ensemble = VerifierEnsemble(members).eval()
    with torch.no_grad():
        metrics = {"train": evaluate_scores(ensemble(x), train, cfg.min_gap), "select": select_metrics}
        if xv is not None:
            metrics["val"] = evaluate_scores(ensemble(xv), val, cfg.min_gap)
    summary = {"kind": "candidate_verifier", "in_dim": members[0].in_dim, "width": cfg.width, "depth": cfg.depth,
               "dropout": cfg.dropout, "world_model": str(world_model_dir),
               "world_model_digest": world_model_digest(world_model_dir), "train_config": asdict(cfg),
               "w_verifier_matched": matched_weight(train), "labels": [str(s) for s in labels],
               "val_labels": [str(s) for s in val_labels or []], "metrics": metrics, "history": history}
    save_verifier(ensemble, Path(out), summary)
    return summary


def matched_weight(data: dict) -> float:
    """The ``w_verifier`` that puts one within-decision standard deviation of ``S_verifier`` on the scale of one of
    ``S_consensus`` (metres), measured on ``data``'s stored predictions: ``RefinerConfig(w_consensus=1,
    w_verifier=matched_weight(train))`` weighs the two alike."""
    from dt_gym.refine.score import consensus

    s = consensus(torch.as_tensor(data["predicted"], dtype=torch.float32))
    return float(s.std(1, unbiased=False).mean())


def add_arguments(p: argparse.ArgumentParser) -> None:
    from dt_gym.config_cli import add_config_arguments

    p.add_argument("--labels", nargs="+", required=True, help="candidate-label directories to train on")
    p.add_argument("--val-labels", nargs="+", default=None,
                   help="candidate-label directories to report on (never used to choose anything)")
    p.add_argument("--world-model", default=None, help="world-model checkpoint (default: the shipped one)")
    p.add_argument("--out", required=True)
    p.add_argument("--threads", type=positive_int, default=None)
    add_config_arguments(p, VerifierTrainConfig, title="training (VerifierTrainConfig)",
                         types={"steps": positive_int, "batch_decisions": positive_int},
                         choices={"loss": ["listwise", "pairwise"]})


def run(args: argparse.Namespace) -> int:
    from dt_gym.bundle import resolve_bundle
    from dt_gym.config_cli import config_from_args

    cfg = config_from_args(args, VerifierTrainConfig)
    if args.threads:
        torch.set_num_threads(args.threads)
    wm = args.world_model or resolve_bundle().require("world_model", "train-verifier")
    s = train_verifier(wm, args.labels, args.out, args.val_labels, cfg)
    for split, m in ((k, v) for k, v in s["metrics"].items() if k != "select"):
        print(f"{split}: {m['decisions']} decisions, pairwise accuracy {m['pairwise_accuracy']:.3f} ({m['pairs']} "
              f"pairs), top-1 {m['top1']:.3f} vs proposal {m['proposal']:.3f}, random {m['random']:.3f}, "
              f"split-sample ceiling {m['split_ceiling']:.3f}")
    print(f"w_verifier_matched {s['w_verifier_matched']:.4g} (RefinerConfig(w_consensus=1, w_verifier=this) weighs "
          f"the verifier like consensus)")
    return 0
