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

__all__ = ["ChunkSampler", "CallableSampler", "PolicyChunkSampler", "checked_samples", "sampler_name"]


def sampler_name(sampler) -> str:
    """How errors name a sampler: the user's function for a :class:`CallableSampler`, else the object's class."""
    fn = getattr(sampler, "fn", sampler)
    return getattr(fn, "__qualname__", None) or type(fn).__name__


def checked_samples(samples, shape: tuple[int, ...], low: torch.Tensor, high: torch.Tensor, sampler,
                    nonfinite: str = "raise", device=None,
                    what: str | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Check what a sampler returned before any of it becomes a candidate: ``((B, n, H, A) float32 chunks, (B,)
    count of dropped samples)``.

    The chunks must be numbers of exactly ``shape``, within ``[low, high]`` (1e-5 slack: never clipped silently,
    a sample outside the action bounds is a sampler bug), and finite. A non-finite sample raises unless
    ``nonfinite="fallback"``: it is then replaced by the row's first finite sample (or left for the caller to
    replace by the proposal when none is finite) and counted. Every error names the sampler.
    """
    what = what or f"sampler {sampler_name(sampler)!r}"
    if not torch.is_tensor(samples):
        arr = np.asarray(samples)
        if arr.dtype.kind not in "fiu":
            raise ValueError(f"{what} returned {arr.dtype} values; it must return ({', '.join(map(str, shape))}) "
                             f"float chunks")
        samples = torch.as_tensor(arr)
    elif samples.dtype.is_complex or samples.dtype == torch.bool:
        raise ValueError(f"{what} returned a {samples.dtype} tensor; it must return float chunks")
    if tuple(samples.shape) != tuple(shape):
        raise ValueError(f"{what} returned chunks of shape {tuple(samples.shape)}, expected {tuple(shape)} (envs, "
                         f"samples, horizon, action dim)")
    x = samples.to(device=device, dtype=torch.float32)
    bad = ~torch.isfinite(x).flatten(2).all(-1)  # (B, n)
    dropped = bad.sum(1)
    if bool(bad.any()):
        if nonfinite != "fallback":
            raise ValueError(f"{what} returned NaN/inf in {int(bad.sum())} of {bad.numel()} samples; fix it or set "
                             f"RefinerConfig(nonfinite='fallback') to drop such samples")
        x = x.clone()  # do not edit the sampler's own tensor
        for b in torch.nonzero(bad.any(1)).flatten().tolist():
            good = torch.nonzero(~bad[b]).flatten()
            x[b, bad[b]] = x[b, good[0]].clone() if len(good) else 0.0  # all bad: the caller puts the proposal there
    lo, hi = low.to(x), high.to(x)
    outside = ((x < lo - 1e-5) | (x > hi + 1e-5)) & ~bad[..., None, None]
    if bool(outside.any()):
        worst = float(torch.maximum(lo - x, x - hi).max())
        raise ValueError(f"{what} returned actions outside the action bounds (by up to {worst:.3g}); candidates "
                         f"must be chunks in the env's action space (clip them there if the policy may overshoot)")
    return x, dropped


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
        if not callable(fn):
            raise TypeError(f"sampler must be a function (obs, n) -> (n, H, A) chunks, got {type(fn).__name__}")
        self.fn, self.observations, self.device = fn, list(observations), torch.device(device)

    def sample(self, n: int) -> tuple[torch.Tensor, None]:
        out = []
        name = sampler_name(self)
        for i, obs in enumerate(self.observations):
            chunk = self.fn(obs, n)
            if not torch.is_tensor(chunk):
                chunk = np.asarray(chunk)
                if chunk.dtype.kind not in "fiu":
                    raise ValueError(f"sampler {name!r}: fn(obs, {n}) returned {chunk.dtype} values for env {i}; it "
                                     f"must return ({n}, H, A) float chunks")
                chunk = torch.as_tensor(chunk)
            if chunk.dim() != 3 or chunk.shape[0] != n:
                raise ValueError(f"sampler {name!r}: fn(obs, {n}) must return ({n}, H, A) chunks, got "
                                 f"{tuple(chunk.shape)} for env {i}")
            out.append(chunk.to(self.device, torch.float32))
        if len({tuple(c.shape) for c in out}) > 1:
            raise ValueError(f"sampler {name!r}: chunk shapes differ between envs ({[tuple(c.shape) for c in out]})")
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
