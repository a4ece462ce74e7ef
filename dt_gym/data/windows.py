"""Dense sliding windows over recorded episodes: the training samples of both stages.

A window starting at step ``t`` is ``(camera views_t, state_t, instruction, trajectory, actions)``
with ``actions = a_{t:t+H}`` and ``trajectory`` the executed EE poses in the chunk-local frame ``B_t`` with the
paper's one-step offset (waypoint ``h`` is the pose observed after ``a_{t+h}``; :func:`dt_gym.geometry.chunk_targets`).
Stage I (policy) uses the trajectory as the planning label; Stage II (world model) uses it as the prediction
target for the recorded chunk. Statistics are computed on the training split only.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from dt_gym.data.episode import DataFormatError, Episode
from dt_gym.data.labels import label_windows
from dt_gym.geometry import base_to_world, quat_align_sign, to_chunk_local
from dt_gym.normalize import compute_stats

__all__ = ["WindowDataset", "split_episodes", "window_trajectories"]


def window_trajectories(ep: Episode, starts: np.ndarray, horizon: int) -> np.ndarray:
    """``(n, H, 7)`` executed trajectories in ``B_t`` for window starts ``t`` (vectorised ``chunk_targets``).

    Windows that run past the episode end repeat the last observed pose. Quaternions are sign-aligned along the
    horizon (each waypoint with its predecessor, the first with the EE orientation at ``t``) so labels never
    jump between ``q`` and ``-q``.
    """
    T = ep.num_steps
    world = base_to_world(ep.ee_pose_base, ep.base_pose)  # (T + 1, 7)
    idx = np.minimum(starts[:, None] + 1 + np.arange(horizon)[None, :], T)  # one-step offset
    traj = to_chunk_local(world[idx], ep.base_pose[starts])  # (n, H, 7)
    ref = to_chunk_local(world[starts][:, None], ep.base_pose[starts])[:, 0, 3:]  # EE orientation at t in B_t
    for h in range(horizon):
        traj[:, h, 3:] = quat_align_sign(traj[:, h, 3:], ref)
        ref = traj[:, h, 3:]
    return traj


def split_episodes(episodes: Sequence[Episode], val_fraction: float, seed: int = 0) -> tuple[list, list]:
    """Split by episode (never by window, so validation windows come from unseen episodes)."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    order = np.random.default_rng(seed).permutation(len(episodes))
    n_val = int(round(val_fraction * len(episodes)))
    if val_fraction > 0 and n_val == 0 and len(episodes) > 1:
        n_val = 1
    val = [episodes[i] for i in sorted(order[:n_val])]
    train = [episodes[i] for i in sorted(order[n_val:])]
    return train, val


class WindowDataset(Dataset):
    """Every window of every episode, as a map-style torch dataset.

    Args:
        episodes: recorded episodes (images optional: ``images=False`` datasets serve state-only models).
        horizon: ``H`` (16 in the paper).
        stride: step between window starts (1 = dense, as the paper).
        pad_end: also start windows in the last ``H - 1`` steps, padding past the end with the last action and
            pose; ``item["valid"]`` marks the real steps.
        images: include the camera views (every episode must have the same ones).
        labels: for an episode with expert labels (a relabelled rollout, :mod:`dt_gym.data.labels`), take each
            window's actions and trajectory from the expert's chunk at that state instead of the executed steps,
            and skip the states it could not label (the policy trains on labels; a world model, which must
            learn what the executed actions did, leaves this off).

    Items are dicts: one ``(Hi, Wi, 3)`` uint8 entry per camera view (e.g. ``head_rgb``, ``wrist_rgb``), ``state``
    ``(S,)`` float32, ``actions``
    ``(H, A)`` float32, ``trajectory`` ``(H, 7)`` float32 in ``B_t``, ``valid`` ``(H,)`` bool, ``instruction`` str,
    ``task`` str, ``episode`` int, ``t`` int, ``steps_to_success`` int (actions from ``t`` to the episode's first
    successful step, -1 if it never succeeds: the value head's target). The default collate stacks them into
    ``(B, ...)`` tensors.
    """

    def __init__(self, episodes: Sequence[Episode], horizon: int = 16, stride: int = 1, pad_end: bool = False,
                 images: bool = True, labels: bool = False):
        if horizon < 1 or stride < 1:
            raise ValueError(f"WindowDataset: horizon and stride must be >= 1, got {horizon}, {stride}")
        if not episodes:
            raise ValueError("WindowDataset: no episodes (the data files, or their split, hold none: check --data "
                             "and --val-fraction)")
        self.horizon, self.images = horizon, images
        states, actions, trajs, valid, to_go = [], [], [], [], []
        frames: dict[str, list[np.ndarray]] = {}
        self.views: tuple[str, ...] | None = None
        index, self.instructions, self.tasks = [], [], []
        offset = 0
        dims = None
        for e, ep in enumerate(episodes):
            T = ep.num_steps
            if dims is None:
                dims = (ep.state.shape[1], ep.actions.shape[1])
            elif (ep.state.shape[1], ep.actions.shape[1]) != dims:
                raise DataFormatError(f"episode {e}: state/action widths {(ep.state.shape[1], ep.actions.shape[1])}"
                                      f" differ from the first episode's {dims}")
            relabel = labels and ep.labels is not None
            last = T - 1 if pad_end or relabel else T - horizon
            if last < 0 or (relabel and not ep.labels.valid[:, 0].any()):
                continue
            if images and not ep.images:
                raise DataFormatError(
                    f"episode {e} has no camera images: it was recorded with obs_mode='state'; record it again "
                    f"without obs_mode='state' (state-only models: WindowDataset(..., images=False))")
            if images and self.views is not None and tuple(sorted(ep.images)) != self.views:
                raise DataFormatError(f"episode {e} has the camera views {sorted(ep.images)}, the first episode "
                                      f"{list(self.views)}")
            if images:
                self.views = tuple(sorted(ep.images))
            if relabel:
                starts, chunk, traj, ok = label_windows(ep.labels, ep.ee_pose_base, ep.base_pose, horizon)
                keep = starts % stride == 0
                starts, chunk, traj, ok = starts[keep], chunk[keep], traj[keep], ok[keep]
                if not len(starts):
                    continue
            else:
                starts = np.arange(0, last + 1, stride)
                steps = np.minimum(starts[:, None] + np.arange(horizon)[None, :], T - 1)
                chunk, ok = ep.actions[steps], starts[:, None] + np.arange(horizon)[None, :] < T
                traj = window_trajectories(ep, starts, horizon)
            actions.append(chunk.astype(np.float32))
            valid.append(ok)
            trajs.append(traj.astype(np.float32))
            hits = np.flatnonzero(np.asarray(ep.success, bool))
            first = int(hits[0]) if hits.size else -1
            to_go.append(np.where((first >= 0) & (starts <= first), first - starts, -1).astype(np.int64))
            states.append(ep.state.astype(np.float32))
            for view, frames_of in ep.images.items() if images else ():
                frames.setdefault(view, []).append(frames_of)
            index.append(np.stack([np.full_like(starts, e), starts, starts + offset], 1))
            offset += T + 1
            self.instructions.append(ep.instruction)
            self.tasks.append(ep.task)
        if not index:
            raise ValueError(f"WindowDataset: every episode is shorter than the horizon {horizon}")
        self.index = np.concatenate(index)  # (n, 3): episode, t, row of observation t in the stacked arrays
        self._state = np.concatenate(states)
        self._actions = np.concatenate(actions)
        self._traj = np.concatenate(trajs)
        self._valid = np.concatenate(valid)
        self._to_go = np.concatenate(to_go)
        self._frames = {view: np.concatenate(f) for view, f in frames.items()}
        self._episode_slot = {e: k for k, e in enumerate(sorted(set(self.index[:, 0].tolist())))}

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        e, t, row = (int(x) for x in self.index[i])
        slot = self._episode_slot[e]
        item = {
            "state": torch.from_numpy(self._state[row]),
            "actions": torch.from_numpy(self._actions[i]),
            "trajectory": torch.from_numpy(self._traj[i]),
            "valid": torch.from_numpy(self._valid[i]),
            "instruction": self.instructions[slot],
            "task": self.tasks[slot],
            "episode": e,
            "t": t,
            "steps_to_success": int(self._to_go[i]),
        }
        for view, frames in self._frames.items():
            item[view] = torch.from_numpy(frames[row])
        return item

    def window_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(state (n, S), actions (n, H, A), trajectory (n, H, 7))`` of every window (views, not copies)."""
        return self._state[self.index[:, 2]], self._actions, self._traj

    def stats(self) -> dict[str, dict[str, list[float]]]:
        """Training-set statistics for ``state`` (window starts), ``actions`` and ``trajectory`` (valid steps)."""
        rows = self.index[:, 2]
        return {
            "state": compute_stats(self._state[rows]),
            "actions": compute_stats(self._actions[self._valid]),
            "trajectory": compute_stats(self._traj[self._valid]),
        }

    @property
    def vocabulary_text(self) -> list[str]:
        """The distinct instructions (for building a tokenizer vocabulary)."""
        return sorted(set(self.instructions))
