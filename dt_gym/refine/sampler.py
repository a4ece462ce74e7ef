"""Chunk samplers: how the refiner draws candidates from a policy itself (``source="policy"`` / ``"renoise"``
and the ``sigma_from_samples`` perturbation scale).

A sampler is bound to one observation batch of ``B`` envs (the replan at hand) and has

* ``sample(n) -> (actions (B, n, H, A), plans (B, n, H, 7) | None)``: ``n`` fresh chunks per env;
* ``renoise(actions (B, H, A), plan (B, H, 7) | None, n, time) -> same``: ``n`` chunks re-sampled near the given
  ones (noised to flow time ``time`` and re-integrated); optional.

:class:`dt_gym.policy.DreamTrajectoryPolicy` binds its own (one batched call per replan, the observation encoded
once). Any other stochastic chunked policy plugs in through :class:`CallableSampler`: a function
``(obs, n) -> (n, H, A)`` per env is all the refiner needs, without knowing the policy's class.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Protocol

import numpy as np
import torch

__all__ = ["ChunkSampler", "CallableSampler"]


class ChunkSampler(Protocol):
    def sample(self, n: int) -> tuple[torch.Tensor, torch.Tensor | None]: ...


class CallableSampler:
    """Adapt ``fn(obs, n) -> (n, H, A)`` (one env's observation, numpy or torch) to a :class:`ChunkSampler`.

    Args:
        fn: the user's sampler, called once per env with that env's (unbatched) observation.
        observations: one observation dict per env of the batch.
        device: where the returned tensors go.
    """

    def __init__(self, fn: Callable[[Mapping, int], np.ndarray], observations: Sequence[Mapping],
                 device: torch.device | str = "cpu"):
        self.fn, self.observations, self.device = fn, list(observations), torch.device(device)

    def sample(self, n: int) -> tuple[torch.Tensor, None]:
        out = []
        for i, obs in enumerate(self.observations):
            chunk = self.fn(obs, n)
            chunk = chunk if torch.is_tensor(chunk) else torch.as_tensor(np.asarray(chunk))
            if chunk.dim() != 3 or chunk.shape[0] != n:
                raise ValueError(f"sampler: fn(obs, {n}) must return ({n}, H, A) chunks, got "
                                 f"{tuple(chunk.shape)} for env {i}")
            out.append(chunk.to(self.device, torch.float32))
        return torch.stack(out), None
