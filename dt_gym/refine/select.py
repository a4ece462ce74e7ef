"""Acceptance rules: which candidate of ``(B, N)`` scores to execute (candidate 0 is always the proposal).

* ``argmax`` - the best score (the paper's rule);
* ``margin`` - the best score, but only if it beats the proposal's by more than ``margin``: a candidate that wins
  by less than the world model's own error is a coin flip, and keeping the policy's chunk is the safe side of it;
* ``softmax`` - sample with probabilities ``softmax(scores / temperature)``.
"""

from __future__ import annotations

import torch

from dt_gym.seeding import multinomial

__all__ = ["select"]


def select(scores: torch.Tensor, rule: str = "argmax", margin: float = 0.0, temperature: float = 1.0,
           generator: torch.Generator | None = None) -> torch.Tensor:
    """``(B, N)`` finite scores -> ``(B,)`` chosen candidate indices. Non-finite scores are never chosen (an env
    whose scores are all non-finite keeps candidate 0)."""
    if scores.dim() != 2:
        raise ValueError(f"select: scores must be (B, N), got {tuple(scores.shape)}")
    ok = torch.isfinite(scores)
    # rows without a finite score fall back to the proposal below; give them harmless zeros meanwhile
    s = torch.where(ok, scores, torch.where(ok.any(1, keepdim=True), -torch.inf, 0.0))
    best = s.argmax(dim=1)
    if rule == "argmax":
        idx = best
    elif rule == "margin":
        gain = s.gather(1, best[:, None])[:, 0] - s[:, 0]
        idx = torch.where(gain > margin, best, torch.zeros_like(best))
    elif rule == "softmax":
        logits = (s - s.max(dim=1, keepdim=True).values) / temperature
        probs = torch.softmax(logits, dim=1)
        idx = multinomial(probs, generator)
    else:
        raise ValueError(f"select: unknown rule {rule!r}; choose from ('argmax', 'margin', 'softmax')")
    return torch.where(ok.any(dim=1), idx, torch.zeros_like(idx))
