"""The world model's success-to-go head: ``V(o_t, s_t, a_{t:t+H}) ~ E[gamma^(steps to success)]`` (0 for a chunk
whose episode fails), the refiner's ``value`` score.

Trained on the Stage II interaction trials, which hold successes and failures (paper, "Stage II: World Model
Training"): the target of the window starting at ``t`` is ``gamma ** (s - t)`` when the episode first succeeds
after action ``s >= t``, else 0. The head reads the fused observation vector (shared with the trajectory
prediction) and the standardized chunk, so ranking candidates costs one small MLP over ``(B, N)`` rows.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from dt_gym.models.encoders import MLP

__all__ = ["ValueHead", "success_to_go"]


def success_to_go(steps_to_success: torch.Tensor, discount: float) -> torch.Tensor:
    """``(B,)`` int steps from the window start to the first success (``< 0``: the episode never succeeds) ->
    ``(B,)`` float targets ``discount ** steps`` (0 for failures)."""
    k = steps_to_success.to(torch.float32)
    return torch.where(k >= 0, torch.as_tensor(discount, dtype=torch.float32) ** k.clamp_min(0), torch.zeros_like(k))


class ValueHead(nn.Module):
    """``(M, D)`` observation vectors and ``(M, H, A)`` standardized chunks -> ``(M,)`` logits of success-to-go."""

    def __init__(self, width: int, horizon: int, action_dim: int):
        super().__init__()
        self.net = MLP(width + horizon * action_dim, width, 1, depth=2)

    def forward(self, vector: torch.Tensor, actions_n: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([vector, actions_n.flatten(1)], -1))[:, 0]

    @staticmethod
    def loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Binary cross-entropy against the soft targets of :func:`success_to_go`."""
        return F.binary_cross_entropy_with_logits(logits.float(), target)
