"""The recurrent trajectory world model the paper uses ("GRU (Used in DT)", world-model architecture table).

The observation context (both image encoders + the state MLP, fused) initializes the hidden state of a
``depth``-layer GRU; the GRU takes one step per action ``a_{t+h}`` and a pose head reads waypoint ``h`` from
the step's output, so waypoint ``h`` depends on actions ``a_t .. a_{t+h}`` only (causal, like execution).
"""

from __future__ import annotations

import torch
from torch import nn

from dt_gym.models.encoders import MLP
from dt_gym.models.world_models.base import TrajectoryWorldModel, WorldModelContext

__all__ = ["GRUWorldModel"]


class GRUWorldModel(TrajectoryWorldModel):
    """``h_0 = tanh(W c)``; ``y_h = GRU(embed(a_h), h_{h-1})``; ``target_h = head(y_h)`` (standardized)."""

    arch = "gru"

    def _build(self) -> None:
        c = self.config
        D, L, A = c.width, c.depth, self.action_input_dim
        self.init_hidden = nn.Linear(D, L * D)
        self.action_embed = MLP(A, D, D, depth=1)
        self.gru = nn.GRU(D, D, num_layers=L, batch_first=True, dropout=c.dropout if L > 1 else 0.0)
        self.head = nn.Sequential(nn.LayerNorm(D), MLP(D, D, 7, depth=1))

    def _predict(self, context: WorldModelContext, actions_n: torch.Tensor) -> torch.Tensor:
        """``(M, H, A)`` standardized actions -> ``(M, H, 7)`` standardized targets."""
        M, L, D = actions_n.shape[0], self.config.depth, self.config.width
        h0 = torch.tanh(self.init_hidden(context.vector)).reshape(M, L, D).transpose(0, 1).contiguous()
        y, _ = self.gru(self.action_embed(actions_n), h0)  # (M, H, D): one GRU step per action
        return self.head(y)
