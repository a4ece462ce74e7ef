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

__all__ = ["ChunkSampler", "CallableSampler", "PolicyChunkSampler"]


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


class PolicyChunkSampler:
    """A flow-matching policy model's own :class:`ChunkSampler` for one replan batch: more samples of the same
    observations (encoded once, the prefix shared by all samples), or re-samples near given chunks.

    ``generator`` is one ``torch.Generator`` or one per observation row (each row's samples from its own episode
    stream, :mod:`dt_gym.seeding`); ``model`` is a
    :class:`~dt_gym.models.policy_model.TrajectoryGuidedPolicyModel` (its ``sample``)."""

    def __init__(self, model, batch: dict, generator, num_steps: int | None,
                 precision: str = "fp32", prefix: tuple[torch.Tensor, torch.Tensor] | None = None):
        self.model, self.batch, self.generator, self.num_steps = model, batch, generator, num_steps
        self.precision = precision
        # the observation's encoding, shared with the replan's proposal (encoded once per replan)
        self.prefix = model.encode_observation(batch) if prefix is None else prefix

    def _shape(self, actions, traj, n):
        if n == 1:  # sample() drops the sample axis for one sample
            actions, traj = actions[:, None], None if traj is None else traj[:, None]
        return actions.clamp(-1.0, 1.0), traj

    def sample(self, n: int):
        a, t = self.model.sample(self.batch, num_steps=self.num_steps, generator=self.generator, num_samples=n,
                                 precision=self.precision, prefix=self.prefix)
        return self._shape(a, t, n)

    def renoise(self, actions: torch.Tensor, plan: torch.Tensor | None, n: int, time: float):
        init = {"actions": actions.repeat_interleave(n, 0)}
        if plan is not None:
            init["trajectory"] = plan.repeat_interleave(n, 0)
        a, t = self.model.sample(self.batch, num_steps=self.num_steps, generator=self.generator, num_samples=n,
                                 init=init, start_time=time, precision=self.precision, prefix=self.prefix)
        return self._shape(a, t, n)
