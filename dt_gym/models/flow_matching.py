"""The one shared conditional flow-matching helper (policy and diffusion world model both use it).

Time convention (openpi / LeRobot, and the paper's Eq. ``joint_flow_interpolation`` with ``sigma = t``):
``t = 1`` is pure noise, ``t = 0`` is data,

    x_t = t * noise + (1 - t) * x,        u_t = d x_t / d t = noise - x,

and sampling integrates the learned velocity ``v(x_t, t) ~ u_t`` with Euler steps from ``t = 1`` to ``t = 0``
(``dt = -1 / K``). This is the opposite of the pi0 paper's notation; openpi chose it and we keep it.

Every function works on a single tensor or on a tuple / list / dict of tensors with a common batch dimension,
so the trajectory and action streams of the policy share one flow time per sample (paper Sec.
"Trajectory-Guided Action Generation": "a shared flow time sigma ... for the two streams").
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import torch

__all__ = ["tree_map", "sample_time_beta", "sample_beta", "interpolate", "euler_integrate", "time_embedding"]

Tree = Any  # a tensor, or a tuple / list / dict of tensors (nested)


def tree_map(fn: Callable[..., torch.Tensor], tree: Tree, *rest: Tree) -> Tree:
    """Apply ``fn`` leaf-wise to a tensor or a (nested) tuple / list / dict of tensors with equal structure."""
    if isinstance(tree, torch.Tensor):
        return fn(tree, *rest)
    if isinstance(tree, Mapping):
        for r in rest:
            if not isinstance(r, Mapping) or set(r) != set(tree):
                raise ValueError(f"tree_map: dict keys differ: {sorted(tree)} vs "
                                 f"{sorted(r) if isinstance(r, Mapping) else type(r).__name__}")
        return {k: tree_map(fn, tree[k], *(r[k] for r in rest)) for k in tree}
    if isinstance(tree, (tuple, list)):
        for r in rest:
            if not isinstance(r, (tuple, list)) or len(r) != len(tree):
                raise ValueError("tree_map: sequences differ in length or type")
        return type(tree)(tree_map(fn, *leaves) for leaves in zip(tree, *rest))
    raise TypeError(f"tree_map: leaves must be tensors, got {type(tree).__name__}")


def _leaves(tree: Tree) -> list[torch.Tensor]:
    if isinstance(tree, torch.Tensor):
        return [tree]
    items = tree.values() if isinstance(tree, Mapping) else tree if isinstance(tree, (tuple, list)) else None
    if items is None:
        raise TypeError(f"flow matching: leaves must be tensors, got {type(tree).__name__}")
    return [leaf for item in items for leaf in _leaves(item)]


def _batch_size(tree: Tree) -> tuple[int, torch.Tensor]:
    leaves = _leaves(tree)
    if not leaves:
        raise ValueError("flow matching: got an empty tree of tensors")
    sizes = {x.shape[0] if x.dim() else None for x in leaves}
    if len(sizes) != 1 or None in sizes:
        raise ValueError(f"flow matching: all tensors need the same batch dimension, got shapes "
                         f"{[tuple(x.shape) for x in leaves]}")
    return sizes.pop(), leaves[0]


def _standard_gamma(shape: torch.Size | tuple[int, ...], concentration: float,
                    generator: torch.Generator | None, device=None) -> torch.Tensor:
    """Gamma(concentration, 1) samples drawn only from ``generator`` (Marsaglia & Tsang 2000, vectorised).

    ``torch.distributions.Gamma`` cannot take a generator, so seeded reproducibility needs this.
    """
    boost = concentration < 1.0
    k = concentration + 1.0 if boost else concentration  # Gamma(k) = Gamma(k + 1) * U^(1/k) for k < 1
    d = k - 1.0 / 3.0
    c = 1.0 / (9.0 * d) ** 0.5
    out = torch.empty(shape, dtype=torch.float64, device=device)
    todo = torch.ones(shape, dtype=torch.bool, device=device)
    for _ in range(1000):  # acceptance is > 95% per round for k >= 1, so this ends after a handful of rounds
        n = int(todo.sum())
        if n == 0:
            break
        x = torch.randn(n, generator=generator, dtype=torch.float64, device=device)
        u = torch.rand(n, generator=generator, dtype=torch.float64, device=device)
        v = (1.0 + c * x) ** 3
        ok = (v > 0) & (torch.log(u) < 0.5 * x * x + d - d * v + d * torch.log(v.clamp_min(1e-300)))
        idx = todo.nonzero(as_tuple=True)
        accepted = tuple(i[ok] for i in idx)
        out[accepted] = (d * v)[ok]
        todo[accepted] = False
    else:
        raise RuntimeError("sample_beta: gamma rejection sampler did not converge")
    if boost:
        u = torch.rand(shape, generator=generator, dtype=torch.float64, device=device)
        out = out * u.pow(1.0 / concentration)
    return out


def sample_beta(shape: tuple[int, ...], alpha: float, beta: float, generator: torch.Generator | None = None,
                device=None) -> torch.Tensor:
    """``Beta(alpha, beta)`` samples of ``shape`` (float32) as ``X / (X + Y)``, ``X ~ Gamma(alpha)``,
    ``Y ~ Gamma(beta)``, drawn only from ``generator`` (or torch's global RNG when it is ``None``)."""
    if not (alpha > 0 and beta > 0):
        raise ValueError(f"sample_beta: alpha and beta must be > 0, got {alpha}, {beta}")
    x = _standard_gamma(tuple(shape), float(alpha), generator, device)
    y = _standard_gamma(tuple(shape), float(beta), generator, device)
    return (x / (x + y)).float()


def sample_time_beta(batch: int, generator: torch.Generator | None = None, alpha: float = 1.5, beta: float = 1.0,
                     scale: float = 0.999, offset: float = 0.001, device=None) -> torch.Tensor:
    """pi0's flow-time distribution: ``t = Beta(alpha, beta) * scale + offset``, shape ``(batch,)``.

    With the defaults (openpi's ``beta(1.5, 1) * 0.999 + 0.001``) the density grows like ``t^0.5`` towards the
    noisy end ``t = 1``, where the velocity is hardest to predict, and ``t`` stays in ``[0.001, 1.0]`` so the
    model never trains at exactly ``t = 0``.

    Args:
        batch: number of samples ``B``.
        generator: source of randomness (seeded for reproducibility); ``None`` uses torch's global RNG.
        alpha, beta: Beta distribution parameters (> 0).
        scale, offset: affine map of the Beta sample; ``offset >= 0`` and ``offset + scale <= 1``.
        device: device of the result (the generator must live there too).

    Returns:
        ``(B,)`` float32 times in ``[offset, offset + scale]``.
    """
    if batch < 0:
        raise ValueError(f"sample_time_beta: batch must be >= 0, got {batch}")
    if not (scale > 0 and offset >= 0 and offset + scale <= 1.0 + 1e-9):
        raise ValueError(f"sample_time_beta: need scale > 0, offset >= 0, offset + scale <= 1; got scale={scale}, "
                         f"offset={offset}")
    return sample_beta((batch,), alpha, beta, generator, device) * scale + offset


def interpolate(x: Tree, noise: Tree, t: torch.Tensor) -> tuple[Tree, Tree]:
    """Flow-matching interpolant and its target velocity (paper Eq. ``joint_flow_interpolation``).

    Args:
        x: data, a tensor ``(B, ...)`` or a tuple / dict of them (e.g. ``{"trajectory": (B, H, 7),
            "actions": (B, H, A)}``).
        noise: same structure and shapes as ``x`` (independent Gaussian noise per stream).
        t: ``(B,)`` flow times, one per sample and shared by every stream.

    Returns:
        ``(x_t, u_t)`` with the structure of ``x``: ``x_t = t * noise + (1 - t) * x`` and ``u_t = noise - x``.
    """
    B, _ = _batch_size(x)
    if t.shape != (B,):
        raise ValueError(f"interpolate: t must have shape ({B},), got {tuple(t.shape)}")

    def _one(xi: torch.Tensor, ni: torch.Tensor) -> torch.Tensor:
        if ni.shape != xi.shape:
            raise ValueError(f"interpolate: noise shape {tuple(ni.shape)} != data shape {tuple(xi.shape)}")
        tb = t.to(xi.dtype).reshape((B,) + (1,) * (xi.dim() - 1))
        return tb * ni + (1.0 - tb) * xi

    x_t = tree_map(_one, x, noise)
    u_t = tree_map(lambda xi, ni: ni - xi, x, noise)
    return x_t, u_t


def euler_integrate(velocity_fn: Callable[[Tree, torch.Tensor], Tree], x1: Tree, num_steps: int,
                    start_time: float = 1.0) -> Tree:
    """Integrate ``dx/dt = velocity_fn(x_t, t)`` from ``t = start_time`` (noise ``x1`` at 1) to ``t = 0`` with
    Euler steps.

    Follows openpi's ``sample_actions`` loop (``dt = -1 / K``, ``x <- x + dt * v``) but counts integer steps and
    computes ``t_k = start_time * (1 - k / K)`` exactly, so the loop always runs exactly ``K`` times regardless of
    floating-point accumulation (openpi guards the same issue with ``time >= -dt / 2``).

    Args:
        velocity_fn: ``(x_t, t) -> v`` with ``x_t`` shaped like ``x1`` and ``t`` a ``(B,)`` tensor; returns the
            same structure as ``x1``. All streams are integrated together with the same time.
        x1: the starting point at ``t = start_time`` (noise at ``t = 1``): a tensor ``(B, ...)`` or a tuple /
            dict of them.
        num_steps: ``K >= 1``.
        start_time: where the integration starts, in ``(0, 1]``; below 1 it continues a partly noised sample
            (``x_s = s * eps + (1 - s) * x``), e.g. to re-sample near a given chunk.

    Returns:
        ``x_0`` with the structure of ``x1``.
    """
    if int(num_steps) != num_steps or num_steps < 1:
        raise ValueError(f"euler_integrate: num_steps must be a positive integer, got {num_steps}")
    if not 0.0 < start_time <= 1.0:
        raise ValueError(f"euler_integrate: start_time must be in (0, 1], got {start_time}")
    K = int(num_steps)
    B, ref = _batch_size(x1)
    dt = -start_time / K
    x = x1
    for k in range(K):
        t = torch.full((B,), start_time * (1.0 - k / K), dtype=ref.dtype, device=ref.device)
        v = velocity_fn(x, t)
        x = tree_map(lambda xi, vi: xi + dt * vi, x, v)
    return x


def time_embedding(t: torch.Tensor, dim: int, min_period: float = 4e-3, max_period: float = 4.0) -> torch.Tensor:
    """Sinusoidal embedding of flow times, as pi0's ``posemb_sincos``: ``(B,)`` -> ``(B, dim)``.

    Periods are log-spaced from ``min_period`` to ``max_period``; with ``t in [0, 1]`` the shortest period
    resolves the fine time steps near the data end and the longest keeps the embedding monotone.
    """
    if dim < 2 or dim % 2:
        raise ValueError(f"time_embedding: dim must be even and >= 2, got {dim}")
    if t.dim() != 1:
        raise ValueError(f"time_embedding: t must be (B,), got {tuple(t.shape)}")
    fraction = torch.linspace(0.0, 1.0, dim // 2, dtype=torch.float64, device=t.device)
    period = min_period * (max_period / min_period) ** fraction
    angle = (2.0 * torch.pi / period)[None, :] * t.double()[:, None]
    return torch.cat([torch.sin(angle), torch.cos(angle)], dim=-1).to(t.dtype)
