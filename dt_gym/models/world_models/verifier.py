"""A same-state verifier: which of several candidate chunks *at one state* is likelier to succeed.

The value head ranks states (which windows succeed) and was never trained to compare chunks of one state; at one
state it did no better than chance. The verifier is trained on exactly that comparison: counterfactual labels
(:mod:`dt_gym.experiments.candidate_labels`: each candidate at a decision point continued ``R`` times from the
saved simulator state) give every candidate an estimated success ``p_hat``, and a within-decision ranking loss
teaches a small head to order the candidates of each decision:

* ``listwise`` - cross-entropy between the softmax of the candidates' scores and the normalized ``p_hat``
  (ListNet's top-one form);
* ``pairwise`` - Bradley-Terry on every pair whose ``p_hat`` differs by at least ``min_gap`` (RoboMonkey trains
  on pairs of the policy's samples at one state).

The head reads what the frozen world model already computes: its fused observation vector (both cameras + the
state), the standardized chunk, and the chunk's predicted trajectory in ``B_t`` relative to the current EE pose.
What ships is a :class:`VerifierEnsemble` of such heads (fits with different seeds and selection splits): its
score, the mean of the members' logits standardized over a decision's candidates, is ``S_verifier`` of the
refiner in within-decision standard deviations, so ``w_verifier`` has one meaning whatever the members' logit
scales (``RefinerConfig(w_verifier=1)`` alone; with consensus, the checkpoint's ``w_verifier_matched`` puts one
standard deviation of it on the scale of one of ``S_consensus``).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from dt_gym.models.encoders import MLP

__all__ = ["VerifierHead", "VerifierEnsemble", "standardize",
           "ranking_loss", "pairwise_accuracy", "top1_success", "verifier_features", "save_verifier",
           "load_verifier", "world_model_digest"]


def verifier_features(vector: torch.Tensor, actions_n: torch.Tensor, predicted: torch.Tensor,
                      ee_pose: torch.Tensor) -> torch.Tensor:
    """``(B, D)`` observation vectors, ``(B, N, H, A)`` standardized chunks, ``(B, N, H, 7)`` predicted
    trajectories and ``(B, 7)`` current EE poses -> ``(B, N, D + H * (A + 7))`` per-candidate inputs (positions
    relative to the current EE, in decimetres so they sit near unit scale; quaternions as predicted)."""
    B, N = actions_n.shape[:2]
    rel = predicted.clone()
    rel[..., :3] = 10.0 * (predicted[..., :3] - ee_pose[:, None, None, :3])
    return torch.cat([vector[:, None].expand(B, N, -1), actions_n.flatten(2), rel.flatten(2)], -1)


class VerifierHead(nn.Module):
    """``(B, N, F)`` per-candidate features (:func:`verifier_features`) -> ``(B, N)`` logits, higher = likelier to
    succeed from this state."""

    def __init__(self, in_dim: int, width: int = 256, depth: int = 2, dropout: float = 0.1):
        super().__init__()
        self.in_dim = int(in_dim)
        self.net = nn.Sequential(nn.LayerNorm(in_dim), nn.Dropout(dropout), MLP(in_dim, width, 1, depth=depth))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features)[..., 0]


def standardize(scores: torch.Tensor) -> torch.Tensor:
    """``(B, N)`` scores standardized over each decision's ``N`` candidates (all-equal scores give zeros)."""
    sd = scores.std(1, keepdim=True, unbiased=False) if scores.shape[1] > 1 else torch.zeros_like(scores[:, :1])
    return (scores - scores.mean(1, keepdim=True)) / torch.where(sd > 0, sd, torch.ones_like(sd))


class VerifierEnsemble(nn.Module):
    """``K`` :class:`VerifierHead` fits: ``(B, N, F)`` features -> ``(B, N)`` the mean of the members'
    :func:`standardize`-d logits (within-decision standard deviations; higher = likelier to succeed)."""

    def __init__(self, members: list[VerifierHead]):
        super().__init__()
        if not members or len({m.in_dim for m in members}) != 1:
            raise ValueError("VerifierEnsemble: need at least one member, all reading the same features")
        self.members = nn.ModuleList(members)
        self.in_dim = members[0].in_dim

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return torch.stack([standardize(m(features)) for m in self.members]).mean(0)


def ranking_loss(logits: torch.Tensor, p_hat: torch.Tensor, kind: str = "listwise", min_gap: float = 0.5,
                 temperature: float = 1.0) -> torch.Tensor:
    """Within-decision ranking loss of ``(D, N)`` logits against ``(D, N)`` estimated success probabilities.

    Decisions whose candidates all have the same ``p_hat`` carry no ranking signal and are skipped (the loss is
    0 if every decision is such)."""
    if logits.shape != p_hat.shape or logits.dim() != 2:
        raise ValueError(f"ranking_loss: logits and p_hat must be the same (D, N), got {tuple(logits.shape)} and "
                         f"{tuple(p_hat.shape)}")
    p = p_hat.to(logits)
    if kind == "listwise":
        informative = (p.max(1).values - p.min(1).values) > 1e-6
        if not bool(informative.any()):
            return logits.sum() * 0.0
        target = p[informative] / p[informative].sum(1, keepdim=True).clamp_min(1e-8)
        logp = F.log_softmax(logits[informative] / temperature, dim=1)
        return -(target * logp).sum(1).mean()
    if kind == "pairwise":
        diff = p[:, :, None] - p[:, None, :]  # (D, N, N): i better than j where > min_gap
        mask = diff >= min_gap
        if not bool(mask.any()):
            return logits.sum() * 0.0
        margin = logits[:, :, None] - logits[:, None, :]
        return F.softplus(-margin[mask]).mean()  # -log sigmoid(s_i - s_j), Bradley-Terry
    raise ValueError(f"ranking_loss: kind must be 'listwise' or 'pairwise', got {kind!r}")


def pairwise_accuracy(scores: torch.Tensor, p_hat: torch.Tensor, min_gap: float = 0.5) -> tuple[float, int]:
    """Fraction of within-decision pairs with ``|p_i - p_j| >= min_gap`` that ``scores`` order like ``p_hat``
    (ties count half), and how many such pairs there were."""
    diff = p_hat[:, :, None] - p_hat[:, None, :]
    mask = diff >= min_gap
    n = int(mask.sum())
    if n == 0:
        return float("nan"), 0
    margin = (scores[:, :, None] - scores[:, None, :])[mask]
    return float(((margin > 0).float() + 0.5 * (margin == 0).float()).mean()), n


def top1_success(scores: torch.Tensor, p_hat: torch.Tensor) -> float:
    """Mean estimated success of each decision's top-scored candidate."""
    best = scores.argmax(1)
    return float(p_hat[torch.arange(len(best)), best].mean())


def world_model_digest(directory: str | Path) -> str:
    """Digest of a world-model checkpoint's weights: a verifier scores that model's features and no other's."""
    return hashlib.sha1((Path(directory) / "model.safetensors").read_bytes()).hexdigest()[:16]


def save_verifier(head: VerifierEnsemble, directory: str | Path, meta: dict) -> Path:
    """``verifier.safetensors`` + ``verifier.json`` (``meta``: its size, the world model it reads, metrics; the
    member count is added)."""
    from safetensors.torch import save_file

    from dt_gym.safe_io import atomic_path, atomic_write_text

    if not isinstance(head, VerifierEnsemble):
        raise TypeError(f"save_verifier: expected a VerifierEnsemble, got {type(head).__name__}")
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    with atomic_path(d / "verifier.safetensors") as tmp:
        save_file({k: v.contiguous() for k, v in head.state_dict().items()}, str(tmp))
    atomic_write_text(d / "verifier.json", json.dumps({**meta, "members": len(head.members)}, indent=1))
    return d


def load_verifier(directory: str | Path, world_model_dir: str | Path | None = None) -> VerifierEnsemble:
    """The :class:`VerifierEnsemble` saved in ``directory``, checked against the world model it was trained on."""
    from safetensors.torch import load_file

    directory = Path(directory)
    try:
        meta = json.loads((directory / "verifier.json").read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{directory}: no verifier.json (train one with dt-gym train-verifier)") from None
    if world_model_dir is not None and meta["world_model_digest"] != world_model_digest(world_model_dir):
        raise ValueError(f"{directory}: this verifier reads the world model {meta['world_model']} (digest "
                         f"{meta['world_model_digest']}), not {world_model_dir}: it scores that model's features")
    head = VerifierEnsemble([VerifierHead(meta["in_dim"], meta["width"], meta["depth"], meta["dropout"])
                             for _ in range(int(meta.get("members", 1)))])
    head.load_state_dict(load_file(str(directory / "verifier.safetensors")))
    return head.eval()
