"""Input checks shared by every trajectory predictor (learned world models and the analytical FK baseline).

Each check converts numpy arrays to tensors, verifies shape, dtype and finiteness, and raises a ``ValueError``
that names the tensor and the expected shape, e.g. ``"head_rgb must be uint8 (B, 96, 96, 3), got float32
(2, 64, 64, 3)"``. Nothing is clipped or cast silently, except float64 -> float32 for float inputs.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

__all__ = ["as_tensor", "check_images", "check_state", "check_actions", "check_trajectory", "check_obs"]


def as_tensor(name: str, x, device: torch.device | None = None) -> torch.Tensor:
    """``x`` (tensor or array-like) as a tensor on ``device``; ``TypeError`` naming ``name`` for anything else."""
    if isinstance(x, torch.Tensor):
        t = x
    elif isinstance(x, np.ndarray | list | tuple):
        t = torch.as_tensor(np.asarray(x))
    else:
        raise TypeError(f"{name} must be a torch.Tensor or numpy array, got {type(x).__name__}")
    return t if device is None else t.to(device)


def _shape(t: torch.Tensor) -> str:
    return str(tuple(t.shape))


def _check_finite(name: str, t: torch.Tensor) -> None:
    # a value check is a graph break under torch.compile; compiled training feeds the loop's own checked windows
    if not torch.compiler.is_compiling() and not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} contains NaN or inf")


def _float(name: str, t: torch.Tensor, expected: str) -> torch.Tensor:
    if not t.is_floating_point():
        raise ValueError(f"{name} must be a float tensor {expected}, got dtype {t.dtype} {_shape(t)}")
    return t.float()


def check_images(name: str, x, image_size: tuple[int, int], batch: int | None = None,
                 device: torch.device | None = None) -> torch.Tensor:
    """A ``(B, Hi, Wi, 3)`` uint8 camera batch (channel-last, as the envs return it); ``image_size = (Hi, Wi)``."""
    t = as_tensor(name, x, device)
    hi, wi = image_size
    expected = f"uint8 (B, {hi}, {wi}, 3)"
    if t.dtype != torch.uint8:
        raise ValueError(f"{name} must be {expected}, got {t.dtype} {_shape(t)}")
    if t.dim() != 4 or tuple(t.shape[1:]) != (hi, wi, 3):
        raise ValueError(f"{name} must be {expected}, got {_shape(t)}")
    _check_batch(name, t, batch, expected)
    return t


def check_state(x, state_dim: int, batch: int | None = None, device: torch.device | None = None) -> torch.Tensor:
    """A ``(B, S)`` float state batch in the embodiment's raw ``state_names`` layout."""
    t = as_tensor("state", x, device)
    expected = f"(B, {state_dim})"
    t = _float("state", t, expected)
    if t.dim() != 2 or t.shape[1] != state_dim:
        raise ValueError(f"state must be {expected}, got {_shape(t)}")
    _check_batch("state", t, batch, expected)
    _check_finite("state", t)
    return t


def check_actions(x, horizon: int, action_dim: int, batch: int | None = None,
                  device: torch.device | None = None, allow_single: bool = True) -> tuple[torch.Tensor, bool]:
    """Candidate chunks ``(B, N, H, A)`` (or one chunk per observation ``(B, H, A)`` if ``allow_single``).

    Returns:
        ``(actions (B, N, H, A) float32, was_single)``; ``was_single`` tells the caller to squeeze ``N`` again.
    """
    t = as_tensor("actions", x, device)
    expected = f"(B, N, {horizon}, {action_dim})" + (f" or (B, {horizon}, {action_dim})" if allow_single else "")
    t = _float("actions", t, expected)
    single = allow_single and t.dim() == 3
    if single:
        t = t.unsqueeze(1)
    if t.dim() != 4 or t.shape[2] != horizon or t.shape[3] != action_dim:
        raise ValueError(f"actions must be {expected} (horizon H={horizon}, action width A={action_dim}), "
                         f"got {_shape(t if not single else t.squeeze(1))}")
    if t.shape[1] == 0:
        raise ValueError(f"actions must hold at least one candidate: expected {expected} with N >= 1, "
                         f"got {_shape(t)}")
    _check_batch("actions", t, batch, expected)
    _check_finite("actions", t)
    return t, single


def check_trajectory(x, horizon: int, batch: int | None = None, device: torch.device | None = None) -> torch.Tensor:
    """Target trajectories ``(B, H, 7)`` (poses in the chunk-local frame ``B_t``)."""
    t = as_tensor("trajectory", x, device)
    expected = f"(B, {horizon}, 7)"
    t = _float("trajectory", t, expected)
    if t.dim() != 3 or tuple(t.shape[1:]) != (horizon, 7):
        raise ValueError(f"trajectory must be {expected}, got {_shape(t)}")
    _check_batch("trajectory", t, batch, expected)
    _check_finite("trajectory", t)
    if bool((t[..., 3:].norm(dim=-1) < 1e-6).any()):
        raise ValueError("trajectory contains a zero quaternion (columns 3:7 must be (w, x, y, z) rotations)")
    return t


def check_obs(obs: Mapping, image_size: tuple[int, int] | None, state_dim: int,
              device: torch.device | None = None, image_keys: tuple[str, ...] = ()
              ) -> dict[str, torch.Tensor]:
    """Check an observation dict; ``image_size=None`` skips the cameras (state-only predictors).

    Args:
        image_keys: the camera views to check (an embodiment's ``image_keys``; required with ``image_size``).

    Returns:
        ``{"state": (B, S) float32}`` plus each view of ``image_keys`` ``(B, Hi, Wi, 3)`` uint8 when checked.
    """
    views = () if image_size is None else tuple(image_keys)
    if image_size is not None and not views:
        raise ValueError("check_obs: image_size given without image_keys (the embodiment's camera views)")
    if not isinstance(obs, Mapping):
        raise TypeError(f"obs must be a dict with {[*views, 'state']}, got {type(obs).__name__}")
    keys = (*views, "state")
    missing = [k for k in keys if k not in obs]
    if missing:
        raise ValueError(f"obs is missing {missing} (has {sorted(obs)})")
    state = check_state(obs["state"], state_dim, device=device)
    if state.shape[0] == 0:
        raise ValueError("state must hold at least one observation, got batch size 0")
    out = {"state": state}
    for k in views:
        out[k] = check_images(k, obs[k], image_size, batch=state.shape[0], device=device)
    return out


def _check_batch(name: str, t: torch.Tensor, batch: int | None, expected: str) -> None:
    if batch is not None and t.shape[0] != batch:
        raise ValueError(f"{name} must be {expected} with B={batch} (the observation batch), got {_shape(t)}")
