"""Torch twins of the :mod:`dt_gym.geometry` functions that models, losses and the refiner need.

Same conventions: quaternions ``(w, x, y, z)``, poses ``[x, y, z, qw, qx, qy, qz]``, broadcasting over leading
dimensions. All functions are differentiable (``quat_angle`` has a finite gradient at zero angle only through
its ``atan2`` form; use :func:`quat_chordal_sq` as a smooth training loss).
"""

from __future__ import annotations

import torch

__all__ = [
    "quat_normalize",
    "quat_mul",
    "quat_conjugate",
    "quat_align_sign",
    "quat_angle",
    "quat_chordal_sq",
    "quat_apply",
    "pose_compose",
    "pose_inverse",
]


def quat_normalize(q: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """``(..., 4)`` to unit quaternions (a zero quaternion maps to a tiny-norm vector, never NaN)."""
    return q / q.norm(dim=-1, keepdim=True).clamp_min(eps)


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a * b`` (apply ``b`` first)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quat_conjugate(q: torch.Tensor) -> torch.Tensor:
    return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


def quat_align_sign(q: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """Flip ``q`` to ``-q`` where ``dot(q, ref) < 0`` (same half of the double cover as ``ref``)."""
    sign = torch.where((q * ref).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    return q * sign


def quat_angle(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Geodesic angle in radians ``[0, pi]`` between unit quaternions; indifferent to ``q`` vs ``-q``."""
    d = quat_mul(quat_conjugate(a), b)
    return 2.0 * torch.atan2(d[..., 1:].norm(dim=-1), d[..., 0].abs())


def quat_chordal_sq(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Smooth double-cover-aware rotation distance ``1 - <a, b>^2`` in ``[0, 1]`` (= ``sin^2(angle / 2)``).

    Zero for ``b = a`` and ``b = -a``; the loss the world models train their orientations with.
    """
    return 1.0 - (a * b).sum(-1).pow(2)


def quat_apply(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate ``(..., 3)`` vectors by unit quaternions ``(..., 4)``."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * torch.linalg.cross(u, v, dim=-1)
    return v + w * t + torch.linalg.cross(u, t, dim=-1)


def pose_compose(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a * b`` for ``(..., 7)`` poses."""
    p = a[..., :3] + quat_apply(a[..., 3:], b[..., :3])
    return torch.cat([p, quat_mul(a[..., 3:], b[..., 3:])], dim=-1)


def pose_inverse(a: torch.Tensor) -> torch.Tensor:
    qi = quat_conjugate(a[..., 3:])
    return torch.cat([-quat_apply(qi, a[..., :3]), qi], dim=-1)
