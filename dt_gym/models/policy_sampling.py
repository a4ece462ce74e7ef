"""Sampling the trajectory-guided policy: K Euler steps of the learned velocity field from noise (or from a
re-noised chunk) to a chunk, with the prefix's keys and values cached once per observation (paper Sec.
"Trajectory-Guided Action Generation", inference). :meth:`TrajectoryGuidedPolicyModel.sample` documents the
arguments; this module holds the integration so the network file keeps only the network.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

from dt_gym.geometry_torch import quat_normalize
from dt_gym.models.flow_matching import euler_integrate
from dt_gym.models.transformer import attention_bias
from dt_gym.seeding import randn

__all__ = ["integrate_chunks"]


def integrate_chunks(model, obs: Mapping, num_steps: int | None, generator, noise: Mapping | None, use_cache: bool,
                     num_samples: int, init: Mapping | None, start_time: float, precision: str,
                     prefix: tuple[torch.Tensor, torch.Tensor] | None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The body of ``model.sample(...)`` (same arguments and returns; see there)."""
    cfg = model.config
    tokens, pad = model.encode_observation(obs) if prefix is None else prefix
    B = tokens.shape[0]
    n = int(num_samples)
    if n < 1:
        raise ValueError(f"sample: num_samples must be >= 1, got {num_samples}")
    M = B * n
    if noise is None:
        dims = model._stream_dims()
        noise = {s: randn((M, cfg.horizon, dims[s]), generator, device=model.device) for s in model.streams}
    x1 = model._check_streams(noise, M, "noise")
    K = cfg.num_inference_steps if num_steps is None else num_steps
    if init is not None:
        if "trajectory" not in init and cfg.trajectory_guidance:
            raise ValueError("sample: init needs 'trajectory' (the plan) for a trajectory-guided policy")
        x_init = model._check_streams({s: init[s] for s in model.streams}, M, "init")
        x1 = {s: start_time * x1[s] + (1.0 - start_time) * model.normalizer.normalize(s, x_init[s])
              for s in model.streams}
        K = max(1, round(K * start_time))
    expert = model._expert_in(precision)
    dtype = next(expert.parameters()).dtype
    prefix = tokens.to(dtype)
    mask = model._attention_mask(pad)
    Np = prefix.shape[1]
    if use_cache:
        cache = expert.prefill(prefix, mask[:, :Np, :Np])
        bias = attention_bias(mask[:, Np:], dtype)  # once, not at every layer of every step
        if n > 1:  # the prefix is encoded once per observation; its keys/values serve all n samples
            cache = [(k.repeat_interleave(n, 0), v.repeat_interleave(n, 0)) for k, v in cache]
            bias = bias.repeat_interleave(n, 0)

        def velocity(x, t):
            e = model.embed_suffix(x, t)
            return model._heads(expert.forward_suffix(e.to(dtype), cache, bias).to(e.dtype))
    else:
        prefix, mask = prefix.repeat_interleave(n, 0), mask.repeat_interleave(n, 0)

        def velocity(x, t):
            e = model.embed_suffix(x, t)
            return model._heads(expert(torch.cat([prefix, e.to(dtype)], 1), mask)[:, Np:].to(e.dtype))

    x0 = euler_integrate(velocity, x1, K, start_time=start_time if init is not None else 1.0)
    shape = (B, n) if n > 1 else (B,)
    actions = model.normalizer.unnormalize("actions", x0["actions"]).reshape(*shape, cfg.horizon, -1)
    if not cfg.trajectory_guidance:
        return actions, None
    traj = model.normalizer.unnormalize("trajectory", x0["trajectory"])
    traj = torch.cat([traj[..., :3], quat_normalize(traj[..., 3:])], -1)
    return actions, traj.reshape(*shape, cfg.horizon, 7)

