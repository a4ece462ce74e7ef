"""Trajectory-prediction errors of the paper's world-model architecture table, per trajectory and summarized.

All functions take predicted and ground-truth trajectories ``(..., H, 7)`` (poses ``[x, y, z, qw, qx, qy, qz]``
in the chunk-local frame ``B_t``; leading shapes broadcast, e.g. ``(B, N, H, 7)`` candidates against a
``(B, 1, H, 7)`` plan) and return one value per trajectory ``(...)``. Predicted quaternions are
unit-normalized and sign-aligned with the ground truth first (paper, "World-Model Architecture Ablation").

* ``xyz_ade`` (m): mean over the ``H`` waypoints of the Euclidean position error.
* ``xyz_fde`` (m): position error of the last waypoint.
* ``angular_ade`` (degrees): mean geodesic rotation angle ``2 atan2(|vec(q^-1 q_hat)|, |w(q^-1 q_hat)|)``.
* ``geodesic_ade`` (unitless, in [0, 1]): mean chordal quaternion distance ``1 - <q, q_hat>^2`` =
  ``sin^2(angle / 2)``. The paper does not define its "Geodesic ADE"; its values (0.014-0.057) are far below
  the angles in radians of the same rows (0.11-0.47 rad), and for the FK row (27.0 degrees) ``sin^2(13.5 deg)
  = 0.054`` is close to the reported 0.057, so this is the quantity we report under that name. It is also the
  rotation loss the world models train with (``dt_gym.geometry_torch.quat_chordal_sq``).

Inputs may be numpy arrays (results come back as numpy) or torch tensors (results stay torch, differentiable).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from dt_gym import geometry_torch as GT

__all__ = [
    "METRIC_NAMES",
    "align_quaternions",
    "xyz_ade",
    "xyz_fde",
    "angular_ade",
    "geodesic_ade",
    "trajectory_errors",
    "summarize_errors",
]

METRIC_NAMES = ("xyz_ade", "xyz_fde", "angular_ade", "geodesic_ade")


def _prepare(pred, target) -> tuple[torch.Tensor, torch.Tensor, bool]:
    was_numpy = not isinstance(pred, torch.Tensor) and not isinstance(target, torch.Tensor)
    tensors = []
    for name, x in (("pred", pred), ("target", target)):
        t = x if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x, dtype=np.float64))
        if not t.is_floating_point() or t.dim() < 2 or t.shape[-1] != 7:
            raise ValueError(f"{name} must be a float (..., H, 7) trajectory, got {t.dtype} {tuple(t.shape)}")
        if not bool(torch.isfinite(t).all()):
            raise ValueError(f"{name} contains NaN or inf")
        if bool((t[..., 3:].norm(dim=-1) < 1e-9).any()):
            raise ValueError(f"{name} contains a zero quaternion")
        tensors.append(t)
    p, g = tensors
    if p.shape[-2] != g.shape[-2]:
        raise ValueError(f"pred and target horizons differ: {tuple(p.shape)} vs {tuple(g.shape)}")
    try:
        torch.broadcast_shapes(p.shape, g.shape)
    except RuntimeError:
        raise ValueError(f"pred {tuple(p.shape)} and target {tuple(g.shape)} do not broadcast") from None
    dtype = torch.promote_types(p.dtype, g.dtype)
    return p.to(dtype), g.to(dtype), was_numpy


def _out(x: torch.Tensor, was_numpy: bool):
    return x.detach().cpu().numpy() if was_numpy else x


def align_quaternions(pred, target):
    """``pred`` with unit quaternions on the same half of the double cover as ``target``'s (``(..., H, 7)``)."""
    p, g, was_numpy = _prepare(pred, target)
    q = GT.quat_align_sign(GT.quat_normalize(p[..., 3:]), GT.quat_normalize(g[..., 3:]))
    return _out(torch.cat([p[..., :3].expand(q.shape[:-1] + (3,)), q], dim=-1), was_numpy)


def _position_errors(p: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    return (p[..., :3] - g[..., :3]).norm(dim=-1)  # (..., H)


def _unit_pair(p: torch.Tensor, g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    gq = GT.quat_normalize(g[..., 3:])
    return GT.quat_align_sign(GT.quat_normalize(p[..., 3:]), gq), gq


def xyz_ade(pred, target):
    """Mean position error over the horizon, metres, ``(...)``."""
    p, g, was_numpy = _prepare(pred, target)
    return _out(_position_errors(p, g).mean(-1), was_numpy)


def xyz_fde(pred, target):
    """Position error of the final waypoint, metres, ``(...)``."""
    p, g, was_numpy = _prepare(pred, target)
    return _out(_position_errors(p, g)[..., -1], was_numpy)


def angular_ade(pred, target):
    """Mean geodesic rotation angle over the horizon, degrees, ``(...)``."""
    p, g, was_numpy = _prepare(pred, target)
    q, gq = _unit_pair(p, g)
    return _out(GT.quat_angle(q, gq).mean(-1) * (180.0 / math.pi), was_numpy)


def geodesic_ade(pred, target):
    """Mean chordal quaternion distance ``1 - <q, q_hat>^2`` over the horizon, ``(...)`` in [0, 1]."""
    p, g, was_numpy = _prepare(pred, target)
    q, gq = _unit_pair(p, g)
    return _out(GT.quat_chordal_sq(q, gq).clamp_min(0.0).mean(-1), was_numpy)


def trajectory_errors(pred, target) -> dict:
    """All four metrics per trajectory: ``{name: (...)}`` (numpy for numpy inputs)."""
    return {name: fn(pred, target) for name, fn in
            (("xyz_ade", xyz_ade), ("xyz_fde", xyz_fde), ("angular_ade", angular_ade),
             ("geodesic_ade", geodesic_ade))}


def summarize_errors(pred, target) -> dict[str, float]:
    """Means of :func:`trajectory_errors` over every trajectory, plus ``"count"`` (number of trajectories)."""
    errs = {k: np.asarray(v.detach().cpu() if isinstance(v, torch.Tensor) else v)
            for k, v in trajectory_errors(pred, target).items()}
    out = {k: float(v.mean()) for k, v in errs.items()}
    out["count"] = int(errs["xyz_ade"].size)
    return out
