"""Expert labels of the states an episode visited (DAgger): per step, the expert's own chunk from that state.

A relabelled rollout is driven by a policy (or a mix of policy and expert), so its executed actions and the poses
they produced stay the honest interaction data a world model trains on. What the *policy* should have done is
stored beside them: for every visited state ``t``, the expert's next ``H`` actions and the poses those actions
produced, simulated from a snapshot of that state (the expert's chunk, with its own trajectory). A window of a
labelled episode therefore pairs the observation at ``t`` with an action chunk and a trajectory that belong
together, exactly as a window of a demonstration does (:mod:`dt_gym.data.windows`).

Arrays (``T`` steps of the episode, ``H`` the label horizon):

* ``actions`` ``(T, H, A)`` float32: the expert's normalized actions from state ``t``;
* ``ee_pose_base`` ``(T, H, 7)`` / ``base_pose`` ``(T, H, 3)`` float64: the observation after each of them (the
  one-step offset of :func:`dt_gym.geometry.chunk_targets`);
* ``valid`` ``(T, H)`` bool: real label steps; ``valid[t, 0]`` False marks a state the expert could not label
  (its window is skipped), a False later cuts a chunk whose continuation could not be labelled (padded with the
  last real step, like the end of an episode).
"""

from __future__ import annotations

from dataclasses import dataclass

import h5py
import numpy as np

from dt_gym.data.h5read import group, has, read_array
from dt_gym.geometry import base_to_world, quat_align_sign, to_chunk_local

__all__ = ["EpisodeLabels", "label_windows", "LABEL_ARRAYS", "write_labels", "read_labels"]

LABEL_ARRAYS = ("actions", "ee_pose_base", "base_pose", "valid")


@dataclass
class EpisodeLabels:
    """Per-step expert chunks of one episode (see the module docstring)."""

    actions: np.ndarray
    ee_pose_base: np.ndarray
    base_pose: np.ndarray
    valid: np.ndarray

    @property
    def horizon(self) -> int:
        return int(self.actions.shape[1])

    @property
    def labelled_steps(self) -> int:
        return int(np.count_nonzero(self.valid[:, 0]))

    def nbytes(self) -> int:
        return sum(np.asarray(getattr(self, k)).nbytes for k in LABEL_ARRAYS)

    def problem(self, T: int, A: int) -> str | None:
        """What is wrong with these labels for an episode of ``T`` steps and ``A`` action channels (``None``: ok)."""
        if self.actions.ndim != 3 or self.actions.shape[0] != T or self.actions.shape[2] != A:
            return f"labels.actions must be (T={T}, H, A={A}), got {self.actions.shape}"
        H = self.actions.shape[1]
        for name, tail in (("ee_pose_base", (7,)), ("base_pose", (3,)), ("valid", ())):
            arr = np.asarray(getattr(self, name))
            if arr.shape != (T, H, *tail):
                return f"labels.{name} must be {(T, H, *tail)}, got {arr.shape}"
        if self.valid.dtype != bool:
            return f"labels.valid must be bool, got {self.valid.dtype}"
        for name in ("actions", "ee_pose_base", "base_pose"):
            if not np.all(np.isfinite(getattr(self, name))):
                return f"labels.{name} contains NaN or inf"
        return None

    @classmethod
    def from_chunks(cls, chunks: list, horizon: int, action_dim: int) -> EpisodeLabels:
        """Stack per-step chunks: each ``None`` (unlabelable state) or ``(actions (h, A), ee (h, 7), base (h, 3))``
        with ``1 <= h <= horizon``; shorter chunks are padded with their last step and marked invalid there."""
        T = len(chunks)
        out = cls(np.zeros((T, horizon, action_dim), np.float32), np.zeros((T, horizon, 7)),
                  np.zeros((T, horizon, 3)), np.zeros((T, horizon), bool))
        out.ee_pose_base[..., 3] = 1.0  # identity quaternions where nothing was labelled
        for t, chunk in enumerate(chunks):
            if chunk is None:
                continue
            a, ee, base = (np.asarray(x) for x in chunk)
            h = len(a)
            if not 1 <= h <= horizon or len(ee) != h or len(base) != h:
                raise ValueError(f"EpisodeLabels.from_chunks: step {t} has a chunk of {h} actions, {len(ee)} and "
                                 f"{len(base)} poses (need 1..{horizon} of each)")
            pad = np.minimum(np.arange(horizon), h - 1)
            out.actions[t], out.ee_pose_base[t], out.base_pose[t] = a[pad], ee[pad], base[pad]
            out.valid[t, :h] = True
        return out


def label_windows(labels: EpisodeLabels, ee_pose_base: np.ndarray, base_pose: np.ndarray, horizon: int):
    """``(starts, actions (n, H, A), trajectory (n, H, 7) in B_t, valid (n, H))`` of every labelled step.

    ``ee_pose_base`` ``(T + 1, 7)`` / ``base_pose`` ``(T + 1, 3)`` are the episode's: ``B_t`` is the base at the
    visited state, and quaternions are sign-aligned along each chunk starting from the EE orientation there, as
    :func:`dt_gym.data.windows.window_trajectories` does for a demonstration."""
    if labels.horizon < horizon:
        raise ValueError(f"labelled chunks hold {labels.horizon} steps, fewer than the horizon {horizon}")
    starts = np.flatnonzero(labels.valid[:, 0])
    world = base_to_world(labels.ee_pose_base[starts, :horizon], labels.base_pose[starts, :horizon])
    traj = to_chunk_local(world, base_pose[starts])
    ref = to_chunk_local(base_to_world(ee_pose_base[starts], base_pose[starts])[:, None], base_pose[starts])[:, 0, 3:]
    for h in range(horizon):
        traj[:, h, 3:] = quat_align_sign(traj[:, h, 3:], ref)
        ref = traj[:, h, 3:]
    return (starts, labels.actions[starts, :horizon].astype(np.float32), traj,
            labels.valid[starts, :horizon].copy())


def write_labels(g: h5py.Group, labels: EpisodeLabels, dataset_options) -> None:
    """Write ``labels`` into the episode group ``g`` as ``g/labels/<array>`` (``dataset_options(data)``: the
    writer's dataset keyword arguments, its checksum)."""
    lab = g.create_group("labels")
    for name in LABEL_ARRAYS:
        lab.create_dataset(name, **dataset_options(np.asarray(getattr(labels, name))))


def read_labels(g: h5py.Group, path) -> EpisodeLabels | None:
    """The labels of the episode group ``g`` (``None`` when it has none); damage is a ``DataFormatError``."""
    if not has(g, "labels", path):
        return None
    lab = group(g, "labels", path)
    return EpisodeLabels(**{name: read_array(lab, name, path) for name in LABEL_ARRAYS})
