"""Cross-attention trajectory world model ("Cross Attention" in the world-model architecture table).

The ``H`` action tokens (with a learned step embedding and the fused observation vector added) are the
queries of a pre-norm Transformer decoder: each block self-attends over the chunk, then cross-attends to the
observation tokens (head-image grid, wrist-image grid and the state token from
:class:`~dt_gym.models.world_models.ObservationEncoder`). A pose head maps each action token to its waypoint.
"""

from __future__ import annotations

import torch
from torch import nn

from dt_gym.models.encoders import MLP
from dt_gym.models.world_models.base import TrajectoryWorldModel, WorldModelContext

__all__ = ["CrossAttentionWorldModel"]


class CrossAttentionWorldModel(TrajectoryWorldModel):
    """Action tokens attend to observation tokens; one waypoint per action token."""

    arch = "cross_attention"
    uses_tokens = True

    def _build(self) -> None:
        c = self.config
        D = c.width
        self._chunk_token_layers()
        self.memory_norm = nn.LayerNorm(D)
        layer = nn.TransformerDecoderLayer(D, c.num_heads, D * c.mlp_ratio, c.dropout, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, c.depth, norm=nn.LayerNorm(D))
        self.head = MLP(D, D, 7, depth=1)

    def _predict(self, context: WorldModelContext, actions_n: torch.Tensor) -> torch.Tensor:
        """``(M, H, A)`` standardized actions -> ``(M, H, 7)`` standardized targets."""
        queries = self.action_embed(actions_n) + self.step_embed + self.context_proj(context.vector)[:, None]
        return self.head(self.decoder(queries, self.memory_norm(context.tokens)))
