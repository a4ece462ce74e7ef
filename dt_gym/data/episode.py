"""The in-memory episode every recorder writes and every reader returns.

Recording convention (ManiSkill's): observation ``i`` is seen *before* action ``i``; an episode of ``T``
actions has ``T + 1`` observations. ``ee_pose_base[i]`` is the EE pose in the base frame at observation ``i``
and ``base_pose[i]`` the planar odometry pose ``(x, y, yaw)`` at observation ``i``; together they give the
paper's chunk-local labels (:func:`dt_gym.geometry.chunk_targets`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # labels import the HDF5 readers, which import this module
    from dt_gym.data.labels import EpisodeLabels

__all__ = ["Episode", "DataFormatError"]


class DataFormatError(ValueError):
    """A dataset file or episode is corrupt or does not match what the reader expects (names the field)."""


@dataclass
class Episode:
    """One recorded episode (all arrays numpy, first axis time).

    Attributes:
        images: ``{view: (T + 1, H, W, 3) uint8}``, one entry per camera view (the embodiment's ``image_keys``;
            empty for state-only recordings). ``head_rgb=`` / ``wrist_rgb=`` are accepted as views of that name
            and stay readable as attributes (dt_gym's two-view robots).
        state: ``(T + 1, S)`` float32 proprio state (layout: the embodiment's ``state_names``).
        actions: ``(T, A)`` float32 normalized env actions in ``[-1, 1]``.
        ee_pose_base: ``(T + 1, 7)`` EE pose ``[x, y, z, qw, qx, qy, qz]`` in the instantaneous base frame.
        base_pose: ``(T + 1, 3)`` planar odometry pose ``(x, y, yaw)``.
        success: ``(T,)`` bool, the env's ``is_success`` after each action.
        instruction: the language instruction.
        task: the task name (e.g. ``"pick_place"``), used for per-task statistics.
        rewards, terminated, truncated: ``(T,)`` as returned by ``env.step``.
        meta: free JSON-serialisable metadata (env id, seed, noise level, ...).
        labels: the expert's chunk from every visited state (:class:`dt_gym.data.labels.EpisodeLabels`) of a
            relabelled (DAgger) rollout, ``None`` otherwise: ``actions`` stay what was executed.
    """

    state: np.ndarray
    actions: np.ndarray
    ee_pose_base: np.ndarray
    base_pose: np.ndarray
    success: np.ndarray
    instruction: str = ""
    task: str = ""
    head_rgb: np.ndarray | None = None
    wrist_rgb: np.ndarray | None = None
    rewards: np.ndarray | None = None
    terminated: np.ndarray | None = None
    truncated: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    images: dict = field(default_factory=dict)
    labels: EpisodeLabels | None = None

    def __post_init__(self):
        self.images = dict(self.images)
        for name in ("head_rgb", "wrist_rgb"):  # the named views and ``images`` are one store
            if getattr(self, name) is not None:
                self.images.setdefault(name, getattr(self, name))
            setattr(self, name, self.images.get(name))

    @property
    def num_steps(self) -> int:
        return int(len(self.actions))

    @property
    def is_success(self) -> bool:
        return bool(np.any(self.success))

    def validate(self, where: str = "episode") -> Episode:
        """Check shapes, dtypes and finiteness; raise :class:`DataFormatError` naming the field."""
        T = self.num_steps
        if self.actions.ndim != 2:
            raise DataFormatError(f"{where}: actions must be (T, A), got {self.actions.shape}")
        expect = {
            "state": (T + 1, None),
            "ee_pose_base": (T + 1, 7),
            "base_pose": (T + 1, 3),
            "success": (T,),
        }
        for name, shape in expect.items():
            arr = getattr(self, name)
            if arr is None or arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
                got = None if arr is None else arr.shape
                raise DataFormatError(f"{where}: {name} must have shape {shape} (T={T}), got {got}")
        for name, arr in self.images.items():
            if not isinstance(name, str) or not name or name == "state":
                raise DataFormatError(f"{where}: camera view names must be non-empty strings other than 'state', "
                                      f"got {name!r}")
            arr = np.asarray(arr)
            if arr.dtype != np.uint8 or arr.ndim != 4 or arr.shape[0] != T + 1 or arr.shape[-1] != 3:
                raise DataFormatError(f"{where}: {name} must be uint8 (T+1, H, W, 3), got {arr.dtype} {arr.shape}")
        for name in ("state", "actions", "ee_pose_base", "base_pose"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise DataFormatError(f"{where}: {name} contains NaN or inf")
        bad = None if self.labels is None else self.labels.problem(T, self.actions.shape[1])
        if bad:
            raise DataFormatError(f"{where}: {bad}")
        return self
