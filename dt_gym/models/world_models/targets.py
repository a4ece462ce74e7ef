"""What the world models predict: the target representation of a chunk-local trajectory, and its statistics.

A trajectory is ``(..., H, 7)`` poses ``[x, y, z, qw, qx, qy, qz]`` in the chunk-local frame ``B_t`` (the base
pose at the replanning step, lifted to z = 0 and held fixed; waypoint ``h`` is the pose after action
``a_{t+h}``, see ``dt_gym.geometry.chunk_targets``). The current EE pose ``e_t`` is in the state
(``Embodiment.ee_state``) in the base frame at ``t``, which *is* ``B_t``, so it is a pose in ``B_t`` too.

With ``relative=True`` (default) the models predict offsets from ``e_t``, both expressed in ``B_t``:
``dp_h = p_h - p_t`` and ``dq_h = q_h * q_t^-1`` (a left, i.e. ``B_t``-frame, rotation), so a model that
outputs the mean offset predicts "the EE stays near where it is" and base yaw appears as a pure ``z`` rotation.
With ``relative=False`` they predict ``[p_h, q_h]`` directly. With a *kinematic prior*
(``WorldModelConfig.kinematic_prior``) the reference is per waypoint: the open-loop FK rollout ``f_h`` of the
same chunk (:class:`dt_gym.models.world_models.fk.AnalyticalFKModel`), so the model predicts only the deviation
``dp_h = p_h - f_h``, ``dq_h = q_h * qf_h^-1`` that kinematics cannot explain (actuator lag, slip, contacts).
Either way the quaternion part is put on the ``w >= 0`` half of the double cover and the 7 target dimensions
are standardized independently with training-set statistics (paper, Stage II), the ``"trajectory"`` entry of
:func:`compute_world_model_stats`.
Predicted quaternions are unit-normalized after un-standardizing.
"""

from __future__ import annotations

import numpy as np
import torch

from dt_gym import geometry_torch as GT
from dt_gym.embodiment import Embodiment
from dt_gym.normalize import compute_stats

__all__ = ["trajectory_to_target", "target_to_trajectory", "compute_world_model_stats", "check_stats"]


def _canonical(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternions on the ``w >= 0`` half of the double cover."""
    q = GT.quat_normalize(q)
    return torch.where(q[..., :1] < 0, -q, q)


def _reference(ref: torch.Tensor, trajectory: torch.Tensor) -> torch.Tensor:
    """A ``(..., 7)`` pose for every waypoint, or ``(..., H, 7)`` per-waypoint references, broadcast to H."""
    return ref if ref.dim() == trajectory.dim() else ref.unsqueeze(-2)


def trajectory_to_target(trajectory: torch.Tensor, ee_pose: torch.Tensor, relative: bool) -> torch.Tensor:
    """Chunk-local poses to the (un-standardized) target representation.

    Args:
        trajectory: ``(..., H, 7)`` poses in ``B_t``.
        ee_pose: ``(..., 7)`` current EE pose in ``B_t``, or ``(..., H, 7)`` per-waypoint references (the FK
            rollout of a kinematic prior).
        relative: offsets from ``ee_pose`` (``True``) or absolute poses.

    Returns:
        ``(..., H, 7)``: ``[dp, dq]`` or ``[p, q]`` with ``w >= 0`` unit quaternions.
    """
    p, q = trajectory[..., :3], trajectory[..., 3:]
    if relative:
        e = _reference(ee_pose, trajectory)
        p = p - e[..., :3]
        q = GT.quat_mul(GT.quat_normalize(q), GT.quat_conjugate(GT.quat_normalize(e[..., 3:])))
    return torch.cat([p, _canonical(q)], dim=-1)


def target_to_trajectory(target: torch.Tensor, ee_pose: torch.Tensor, relative: bool) -> torch.Tensor:
    """Inverse of :func:`trajectory_to_target`: ``(..., H, 7)`` targets to ``(..., H, 7)`` poses in ``B_t``
    with unit quaternions (the quaternion part of ``target`` need not be unit)."""
    p, q = target[..., :3], GT.quat_normalize(target[..., 3:])
    if relative:
        e = _reference(ee_pose, target)
        p = p + e[..., :3]
        q = GT.quat_normalize(GT.quat_mul(q, GT.quat_normalize(e[..., 3:])))
    return torch.cat([p, q], dim=-1)


def compute_world_model_stats(embodiment: Embodiment, state, actions, trajectory, relative: bool = True,
                              min_std: float = 1e-3, prior=None) -> dict[str, dict[str, list[float]]]:
    """Training-set standardization statistics every world model is built with (and saves).

    Args:
        embodiment: the layout ``state`` and ``actions`` follow.
        state: ``(M, S)`` raw states at the window starts.
        actions: ``(M, H, A)`` normalized env actions of the windows.
        trajectory: ``(M, H, 7)`` executed trajectories in ``B_t``.
        relative: the target representation (must match ``WorldModelConfig.relative``).
        min_std: floor on every std (constant channels, e.g. an unused torso joint).
        prior: ``(M, H, 7)`` open-loop FK rollouts of the windows' chunks for a kinematic-prior model: the
            trajectory statistics are then those of the deviation from the prior, and a ``"prior"`` entry
            standardizes the prior itself (as offsets from the current EE pose), which the model reads as input.

    Returns:
        ``{"state": S dims, "actions": A dims, "trajectory": 7 dims of the target representation[, "prior": 7]}``,
        each ``{"mean": [...], "std": [...]}``.
    """
    state = np.asarray(state, dtype=np.float64)
    actions = np.asarray(actions, dtype=np.float64)
    trajectory = np.asarray(trajectory, dtype=np.float64)
    S, A = embodiment.state_dim, embodiment.action_dim
    if state.ndim != 2 or state.shape[1] != S:
        raise ValueError(f"compute_world_model_stats: state must be (M, {S}), got {state.shape}")
    M = state.shape[0]
    if actions.ndim != 3 or actions.shape[0] != M or actions.shape[2] != A:
        raise ValueError(f"compute_world_model_stats: actions must be ({M}, H, {A}), got {actions.shape}")
    H = actions.shape[1]
    if trajectory.shape != (M, H, 7):
        raise ValueError(f"compute_world_model_stats: trajectory must be ({M}, {H}, 7), got {trajectory.shape}")
    for name, x in (("state", state), ("actions", actions), ("trajectory", trajectory)):
        if not np.all(np.isfinite(x)):
            raise ValueError(f"compute_world_model_stats: {name} contains NaN or inf")
    ee = torch.from_numpy(state[:, list(embodiment.ee_state)])
    out = {"state": compute_stats(state, min_std), "actions": compute_stats(actions, min_std)}
    if prior is None:
        target = trajectory_to_target(torch.from_numpy(trajectory), ee, relative).numpy()
    else:
        prior = torch.as_tensor(np.asarray(prior, dtype=np.float64))
        if prior.shape != (M, H, 7) or not torch.isfinite(prior).all():
            raise ValueError(f"compute_world_model_stats: prior must be finite ({M}, {H}, 7), got {tuple(prior.shape)}")
        target = trajectory_to_target(torch.from_numpy(trajectory), prior, True).numpy()
        out["prior"] = compute_stats(trajectory_to_target(prior, ee, True).numpy(), min_std)
    out["trajectory"] = compute_stats(target, min_std)
    return out


def check_stats(stats: dict, embodiment: Embodiment, prior: bool = False) -> None:
    """Raise ``ValueError`` unless ``stats`` has ``state`` (S), ``actions`` (A) and ``trajectory`` (7) entries
    (and ``prior`` (7) for a kinematic-prior model)."""
    want = {"state": embodiment.state_dim, "actions": embodiment.action_dim, "trajectory": 7,
            **({"prior": 7} if prior else {})}
    for name, dim in want.items():
        if name not in stats:
            raise ValueError(f"world-model stats are missing {name!r} (have {sorted(stats)}); build them with "
                             f"compute_world_model_stats")
        for k in ("mean", "std"):
            if k not in stats[name] or len(stats[name][k]) != dim:
                got = len(stats[name][k]) if k in stats[name] else None
                raise ValueError(f"world-model stats[{name!r}][{k!r}] must have {dim} entries for embodiment "
                                 f"{embodiment.name!r}, got {got}")
