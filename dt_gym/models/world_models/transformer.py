"""One-shot Transformer trajectory world model ("One-shot Transformer" in the world-model architecture table).

The fused observation vector is one context token; the ``H`` actions are ``H`` tokens (with a learned step
embedding). A bidirectional pre-norm Transformer encoder reads all ``1 + H`` tokens and a pose head maps each
action token to its waypoint, so the whole trajectory is predicted at once.
"""

from __future__ import annotations

import torch
from torch import nn

from dt_gym.models.encoders import MLP
from dt_gym.models.world_models.base import TrajectoryWorldModel, WorldModelContext

__all__ = ["TransformerWorldModel", "transformer_encoder"]


def transformer_encoder(width: int, depth: int, num_heads: int, mlp_ratio: int, dropout: float) -> nn.Module:
    """``depth`` pre-norm GELU self-attention blocks (``batch_first``), followed by a final LayerNorm."""
    layer = nn.TransformerEncoderLayer(width, num_heads, width * mlp_ratio, dropout, activation="gelu",
                                       batch_first=True, norm_first=True)
    return nn.Sequential(nn.TransformerEncoder(layer, depth, enable_nested_tensor=False), nn.LayerNorm(width))


class TransformerWorldModel(TrajectoryWorldModel):
    """``[context token, action tokens] -> encoder -> head`` on the action positions."""

    arch = "transformer"

    def _build(self) -> None:
        c = self.config
        D = c.width
        self._chunk_token_layers()
        self.encoder = transformer_encoder(D, c.depth, c.num_heads, c.mlp_ratio, c.dropout)
        self.head = MLP(D, D, 7, depth=1)

    def _predict(self, context: WorldModelContext, actions_n: torch.Tensor) -> torch.Tensor:
        """``(M, H, A)`` standardized actions -> ``(M, H, 7)`` standardized targets."""
        tokens = torch.cat([self.context_proj(context.vector).unsqueeze(1),
                            self.action_embed(actions_n) + self.step_embed], dim=1)  # (M, 1 + H, D)
        return self.head(self.encoder(tokens)[:, 1:])
