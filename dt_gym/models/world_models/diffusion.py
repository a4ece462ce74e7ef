"""Diffusion (flow-matching) trajectory world model ("Diffusion" in the world-model architecture table).

The model denoises the standardized target trajectory ``x`` ``(H, 7)`` conditioned on the observation and the
candidate chunk, with the project's flow-matching convention (:mod:`dt_gym.models.flow_matching`: ``t = 1``
noise, ``t = 0`` data, ``x_t = t * eps + (1 - t) * x``, target velocity ``u = eps - x``, Euler from 1 to 0).

The velocity network is a bidirectional Transformer over ``[context token, time token, H waypoint tokens]``
where waypoint token ``h`` is ``embed(x_t[h]) + embed(a_h) + step_h``.

Sampling for scoring must be deterministic and the same for a candidate whatever batch it is scored in, so
:meth:`DiffusionWorldModel.rollout` starts the probability-flow ODE from the noise *mean* ``eps = 0`` unless
``noise`` is given (pass ``noise`` ``(B, N, H, 7)`` for stochastic samples).
"""

from __future__ import annotations

import torch
from torch import nn

from dt_gym.models.encoders import MLP
from dt_gym.models.flow_matching import euler_integrate, interpolate, sample_time_beta, time_embedding
from dt_gym.models.world_models.base import TrajectoryWorldModel, WorldModelContext
from dt_gym.models.world_models.inputs import as_tensor
from dt_gym.models.world_models.transformer import transformer_encoder

__all__ = ["DiffusionWorldModel"]


class DiffusionWorldModel(TrajectoryWorldModel):
    """Flow-matching denoiser of the trajectory given the context and the actions."""

    arch = "diffusion"

    def _build(self) -> None:
        c = self.config
        D = c.width
        self._chunk_token_layers()
        self.time_mlp = MLP(D, D, D, depth=1)
        self.x_embed = nn.Linear(7, D)
        self.encoder = transformer_encoder(D, c.depth, c.num_heads, c.mlp_ratio, c.dropout)
        self.head = MLP(D, D, 7, depth=1)

    def velocity(self, context: WorldModelContext, actions_n: torch.Tensor, x_t: torch.Tensor,
                 t: torch.Tensor) -> torch.Tensor:
        """Predicted velocity ``v(x_t, t)`` ``(M, H, 7)`` for noisy targets ``x_t`` ``(M, H, 7)``, times ``(M,)``."""
        time_tok = self.time_mlp(time_embedding(t, self.config.width))
        waypoints = self.x_embed(x_t) + self.action_embed(actions_n) + self.step_embed
        tokens = torch.cat([self.context_proj(context.vector).unsqueeze(1), time_tok.unsqueeze(1), waypoints], 1)
        return self.head(self.encoder(tokens)[:, 2:])

    def _predict(self, context: WorldModelContext, actions_n: torch.Tensor,
                 noise: torch.Tensor | None = None) -> torch.Tensor:
        """Euler-integrate from ``noise`` ``(M, H, 7)`` (zeros if ``None``) at ``t = 1`` to the data at ``t = 0``."""
        M, H = actions_n.shape[:2]
        x1 = actions_n.new_zeros(M, H, 7) if noise is None else noise
        return euler_integrate(lambda x, t: self.velocity(context, actions_n, x, t), x1,
                               self.config.diffusion_steps)

    def rollout(self, context: WorldModelContext, actions, noise=None) -> torch.Tensor:
        """As :meth:`TrajectoryWorldModel.rollout`; ``noise`` ``(B, N, H, 7)`` optionally replaces the
        deterministic ``eps = 0`` start of the sampler."""
        if noise is None:
            return super().rollout(context, actions)
        n = as_tensor("noise", noise, self.device)
        shape = getattr(actions, "shape", None)
        if shape is None or n.shape != (*tuple(shape[:3]), 7) or not n.is_floating_point():
            raise ValueError(f"noise must be float (B, N, H, 7) matching actions {tuple(shape or ())}, "
                             f"got {n.dtype} {tuple(n.shape)}")
        if not bool(torch.isfinite(n).all()):
            raise ValueError("noise contains NaN or inf")
        return super().rollout(context, actions, noise=n.float().reshape(-1, *n.shape[2:]))

    def _loss(self, context: WorldModelContext, actions_n: torch.Tensor,
              target_n: torch.Tensor) -> dict[str, torch.Tensor]:
        """Conditional flow matching: ``mean |v(x_t, t) - (eps - x)|^2`` with ``t ~ Beta`` (openpi); ``t`` and
        ``eps`` come from torch's global RNG (seed it with ``torch.manual_seed`` for reproducible steps)."""
        c = self.config
        t = sample_time_beta(target_n.shape[0], alpha=c.time_beta_alpha, beta=c.time_beta_beta,
                             device=target_n.device)
        x_t, u_t = interpolate(target_n, torch.randn_like(target_n), t)
        flow = (self.velocity(context, actions_n, x_t, t).float() - u_t).pow(2).mean()
        return {"loss": flow, "flow_loss": flow.detach()}
