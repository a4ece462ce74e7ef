"""AR(1) Gaussian perturbations of action chunks (paper, Sec. "Action Refinement with a Trajectory World Model").

Each action dimension of a perturbation chunk is an independent stationary AR(1) process over the horizon,

    e_0 = sigma * z_0,    e_h = rho * e_{h-1} + sigma * sqrt(1 - rho^2) * z_h,    z ~ N(0, 1),

so every ``e_h`` has marginal standard deviation ``sigma`` and lag-one correlation ``rho`` (paper: sigma = 0.05,
rho = 0.9). Correlated noise bends a chunk smoothly instead of adding per-step jitter, the same idea as
stable-baselines3's Ornstein-Uhlenbeck action noise, batched over envs x candidates x horizon.
"""

from __future__ import annotations

import math

import torch

from dt_gym.seeding import randn

__all__ = ["ar1_noise", "make_candidates"]


def ar1_noise(shape: tuple[int, ...], sigma: float, rho: float, generator: torch.Generator | None = None,
              dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """AR(1) noise of shape ``(..., H, A)``, correlated along the horizon axis ``-2``.

    Args:
        shape: output shape, e.g. ``(B, N - 1, H, A)``.
        sigma: marginal standard deviation (>= 0).
        rho: lag-one correlation in ``[0, 1)``.
        generator: torch generator for reproducible draws (the noise is drawn on its device), or one per row of
            the leading axis (each env's candidates from its own episode's stream, :mod:`dt_gym.seeding`).
    """
    if sigma < 0 or not 0.0 <= rho < 1.0:
        raise ValueError(f"ar1_noise: need sigma >= 0 and 0 <= rho < 1, got sigma={sigma}, rho={rho}")
    if len(shape) < 2:
        raise ValueError(f"ar1_noise: shape must be (..., H, A), got {shape}")
    z = randn(shape, generator, dtype)
    out = torch.empty_like(z)
    innov = sigma * math.sqrt(1.0 - rho * rho)
    out[..., 0, :] = sigma * z[..., 0, :]
    for h in range(1, shape[-2]):  # H = 16 steps: a loop over time, not over candidates
        out[..., h, :] = rho * out[..., h - 1, :] + innov * z[..., h, :]
    return out


def make_candidates(actions: torch.Tensor, num_candidates: int, sigma: float, rho: float, low: torch.Tensor,
                    high: torch.Tensor, generator: torch.Generator | None = None, dims: tuple[int, ...] = (),
                    scale: torch.Tensor | None = None) -> torch.Tensor:
    """The candidate set ``{a} U {clip(a + e_i), i = 1..N-1}`` of the paper, in the env's action space.

    Args:
        actions: ``(B, H, A)`` proposed chunks.
        num_candidates: ``N`` (candidate 0 is always the unperturbed chunk).
        low, high: ``(A,)`` or ``(H, A)`` action bounds; perturbed candidates are clipped to them.
        dims: action channels to perturb (empty: all), e.g. every channel but the gripper.
        scale: optional ``(B, H, A)`` per-step, per-channel multiplier of ``sigma`` (e.g. the policy's own sample
            spread), broadcast over candidates.

    Returns:
        ``(B, N, H, A)`` candidates.
    """
    if actions.dim() != 3:
        raise ValueError(f"make_candidates: actions must be (B, H, A), got {tuple(actions.shape)}")
    if num_candidates < 1:
        raise ValueError(f"make_candidates: num_candidates must be >= 1, got {num_candidates}")
    B, H, A = actions.shape
    base = actions[:, None]
    if num_candidates == 1:
        return base.clone()
    noise = ar1_noise((B, num_candidates - 1, H, A), sigma, rho, generator, actions.dtype).to(actions.device)
    if scale is not None:
        if scale.shape != (B, H, A):
            raise ValueError(f"make_candidates: scale must be (B, H, A) = {(B, H, A)}, got {tuple(scale.shape)}")
        noise = noise * scale[:, None].to(noise)
    if dims:
        bad = [d for d in dims if not 0 <= d < A]
        if bad:
            raise ValueError(f"make_candidates: perturb dims {bad} are not action channels of A={A}")
        mask = torch.zeros(A, dtype=noise.dtype, device=noise.device)
        mask[list(dims)] = 1.0
        noise = noise * mask
    perturbed = torch.maximum(torch.minimum(base + noise, high.to(actions)), low.to(actions))
    return torch.cat([base, perturbed], dim=1)
