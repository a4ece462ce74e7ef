"""Input checking and label preparation for the trajectory-guided policy.

Batches are dicts (``dt_gym.data`` windows or env observations stacked over ``B``):

* ``head_rgb``, ``wrist_rgb``: ``(B, Hi, Wi, 3)`` uint8 (the embodiment's ``image_keys``);
* ``state``: ``(B, S)`` float, raw, in the embodiment's ``state_names`` layout;
* ``instruction``: ``list[str]`` of length ``B``;
* training only: ``actions`` ``(B, H, A)`` env-normalized actions in ``[-1, 1]`` and ``trajectory`` ``(B, H, 7)``
  future EE poses in the chunk-local frame ``B_t`` (one-step offset, ``dt_gym.geometry.chunk_targets``).

Quaternion sign (where and why): ``q`` and ``-q`` are the same rotation, but a flow over raw labels would have to
jump between them. :func:`align_trajectory_quaternions` makes the first waypoint's quaternion lie in the same
half of the double cover as the current EE orientation (the state's ``ee_state`` entries, which are the EE pose
in the base frame at ``t``, i.e. in ``B_t``) and every later waypoint in the same half as the previous one. The
policy applies it to labels before standardization in ``compute_loss``, and :func:`policy_stats` applies it
before computing the trajectory statistics, so training targets are continuous in time and in the state. The
state's own quaternion is used as the simulator reports it (no canonical hemisphere such as ``w >= 0``: a
top-down gripper sits right at ``w = 0``, where such a rule would flip back and forth).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from dt_gym.embodiment import Embodiment
from dt_gym.geometry_torch import quat_align_sign
from dt_gym.normalize import compute_stats

__all__ = ["to_tensor", "check_observation", "check_labels", "align_trajectory_quaternions", "policy_stats"]


def to_tensor(x, name: str, device: torch.device | None = None) -> torch.Tensor:
    """``np.ndarray`` / tensor -> tensor on ``device``, with a ``TypeError`` naming ``name`` otherwise."""
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(np.ascontiguousarray(x))
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"batch[{name!r}] must be a numpy array or torch tensor, got {type(x).__name__}")
    return x.to(device) if device is not None else x


def _finite(x: torch.Tensor, name: str, shape: str) -> torch.Tensor:
    if not x.dtype.is_floating_point:
        raise ValueError(f"batch[{name!r}] must be floating point {shape}, got {x.dtype}")
    # a value check is a graph break under torch.compile; compiled training feeds the loop's own checked windows
    if not torch.compiler.is_compiling() and not bool(torch.isfinite(x).all()):
        raise ValueError(f"batch[{name!r}] {shape} contains NaN or inf")
    return x.float()


def check_observation(obs: Mapping, embodiment: Embodiment, image_size: tuple[int, int],
                      device: torch.device | None = None) -> tuple[int, dict]:
    """Validate an observation batch and convert it to tensors on ``device``.

    Returns:
        ``(B, {image_key: (B, Hi, Wi, 3) uint8, "state": (B, S) float32, "instruction": list[str]})``.

    Raises:
        ValueError / TypeError naming the key and the expected shape or type.
    """
    if not isinstance(obs, Mapping):
        raise TypeError(f"observation batch must be a dict, got {type(obs).__name__}")
    need = (*embodiment.image_keys, "state", "instruction")
    missing = [k for k in need if k not in obs]
    if missing:
        raise ValueError(f"observation batch is missing {missing} (needs {list(need)})")
    out: dict = {}
    Hi, Wi = image_size
    B = None
    for key in embodiment.image_keys:
        img = to_tensor(obs[key], key, device)
        B = img.shape[0] if B is None and img.dim() == 4 else B
        want = f"({B if B is not None else 'B'}, {Hi}, {Wi}, 3) uint8"
        if img.dim() != 4 or tuple(img.shape[1:]) != (Hi, Wi, 3) or img.shape[0] != B:
            raise ValueError(f"batch[{key!r}] must be {want}, got {tuple(img.shape)}")
        if img.dtype != torch.uint8:
            raise ValueError(f"batch[{key!r}] must be {want}, got dtype {img.dtype}")
        out[key] = img
    S = embodiment.state_dim
    state = to_tensor(obs["state"], "state", device)
    if state.shape != (B, S):
        raise ValueError(f"batch['state'] must be ({B}, {S}) for embodiment {embodiment.name!r}, got "
                         f"{tuple(state.shape)}")
    out["state"] = _finite(state, "state", f"({B}, {S})")
    instr = obs["instruction"]
    if isinstance(instr, str) or not isinstance(instr, (list, tuple)) or not all(isinstance(s, str) for s in instr):
        raise TypeError(f"batch['instruction'] must be a list of {B} str, got {type(instr).__name__}")
    if len(instr) != B:
        raise ValueError(f"batch['instruction'] has {len(instr)} entries for a batch of {B}")
    out["instruction"] = list(instr)
    return B, out


def check_labels(batch: Mapping, B: int, horizon: int, action_dim: int, need_trajectory: bool,
                 device: torch.device | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Validate training labels: ``actions`` ``(B, H, A)`` and (if needed) ``trajectory`` ``(B, H, 7)``."""
    shapes = {"actions": (B, horizon, action_dim), "trajectory": (B, horizon, 7)}
    out = []
    for key in ("actions", "trajectory") if need_trajectory else ("actions",):
        if key not in batch:
            raise ValueError(f"training batch is missing {key!r} {shapes[key]}")
        x = to_tensor(batch[key], key, device)
        if tuple(x.shape) != shapes[key]:
            raise ValueError(f"batch[{key!r}] must be {shapes[key]}, got {tuple(x.shape)}")
        out.append(_finite(x, key, str(shapes[key])))
    if not need_trajectory:
        out.append(None)
    return out[0], out[1]


def align_trajectory_quaternions(trajectory: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Sign-align the quaternions of ``(..., H, 7)`` poses: waypoint 0 to ``reference`` ``(..., 4)``, waypoint ``h``
    to waypoint ``h - 1`` (see the module docstring). Positions are unchanged; all poses stay in ``B_t``."""
    if trajectory.shape[-1] != 7 or reference.shape[-1] != 4 or trajectory.shape[:-2] != reference.shape[:-1]:
        raise ValueError(f"align_trajectory_quaternions: need (..., H, 7) poses and (..., 4) references, got "
                         f"{tuple(trajectory.shape)} and {tuple(reference.shape)}")
    quats, prev = [], reference
    for h in range(trajectory.shape[-2]):
        prev = quat_align_sign(trajectory[..., h, 3:], prev)
        quats.append(prev)
    return torch.cat([trajectory[..., :3], torch.stack(quats, dim=-2)], dim=-1)


def policy_stats(embodiment: Embodiment, state, actions, trajectory=None, min_std: float = 1e-3) -> dict:
    """Training-set statistics for the policy's :class:`dt_gym.normalize.Normalizer`.

    Args:
        embodiment: gives the state layout (``ee_state`` supplies the sign references).
        state: ``(N, S)`` raw states at the chunk starts.
        actions: ``(N, H, A)`` action chunks (or ``(M, A)`` single actions).
        trajectory: ``(N, H, 7)`` trajectory labels in ``B_t`` for the same ``N`` chunks, or ``None`` for an
            action-only model; quaternions are sign-aligned first, exactly as ``compute_loss`` does.
        min_std: floor on each standard deviation.

    Returns:
        ``{"state": ..., "actions": ...[, "trajectory": ...]}``, each ``{"mean": [D], "std": [D]}``.
    """
    state = np.asarray(state, dtype=np.float64)
    if state.ndim != 2 or state.shape[1] != embodiment.state_dim:
        raise ValueError(f"policy_stats: state must be (N, {embodiment.state_dim}), got {state.shape}")
    actions = np.asarray(actions, dtype=np.float64)
    if actions.shape[-1] != embodiment.action_dim:
        raise ValueError(f"policy_stats: actions must be (..., {embodiment.action_dim}), got {actions.shape}")
    stats = {"state": compute_stats(state, min_std), "actions": compute_stats(actions, min_std)}
    if trajectory is not None:
        traj = torch.as_tensor(np.asarray(trajectory, dtype=np.float64))
        if traj.dim() != 3 or traj.shape[0] != state.shape[0] or traj.shape[-1] != 7:
            raise ValueError(f"policy_stats: trajectory must be ({state.shape[0]}, H, 7), got {tuple(traj.shape)}")
        ref = torch.as_tensor(state[:, list(embodiment.ee_state[3:])])
        stats["trajectory"] = compute_stats(align_trajectory_quaternions(traj, ref).numpy(), min_std)
    return stats
