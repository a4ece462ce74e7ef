"""Episode files: one HDF5 group per episode, laid out like ManiSkill / MS-HAB demos, plus a JSON sidecar.

Layout (``T`` actions, ``T + 1`` observations)::

    FILE.h5  attrs: format="dt_gym.episodes", schema_version, embodiment (JSON layout)
      traj_<i>/obs/head_rgb      (T+1, H, W, 3) uint8  (gzip; absent for state-only recordings)
      traj_<i>/obs/wrist_rgb     (T+1, H, W, 3) uint8
      traj_<i>/obs/state         (T+1, S) float32
      traj_<i>/actions           (T, A) float32   normalized env actions
      traj_<i>/success, terminated, truncated   (T,) bool;  rewards (T,) float32
      traj_<i>/ee_pose_base      (T+1, 7) float64 EE pose in the instantaneous base frame (w, x, y, z quats)
      traj_<i>/base_pose         (T+1, 3) float64 planar odometry (x, y, yaw)
      traj_<i> attrs: instruction, task, meta (JSON)
    FILE.json  {"format", "schema_version", "env_info": {"env_id", "env_kwargs", "max_episode_steps"},
                "embodiment", "episodes": [{"episode_id", "episode_seed", "success", "elapsed_steps",
                "instruction", "task", ...}]}

Files recorded in MS-HAB's own layout (``traj_<i>/obs/agent/...``) are read through
:mod:`dt_gym.data.mshab_format` by :func:`open_episodes`.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np

from dt_gym.data.episode import DataFormatError, Episode

__all__ = ["FORMAT", "SCHEMA_VERSION", "EpisodeWriter", "EpisodeFile", "open_episodes", "sidecar_path"]

FORMAT = "dt_gym.episodes"
SCHEMA_VERSION = 1
_OBS_ARRAYS = ("state", "head_rgb", "wrist_rgb")
_STEP_ARRAYS = ("actions", "success", "terminated", "truncated", "rewards")
_POSE_ARRAYS = ("ee_pose_base", "base_pose")


def sidecar_path(path: str | Path) -> Path:
    return Path(path).with_suffix(".json")


class EpisodeWriter:
    """Append episodes to an HDF5 file and keep its JSON sidecar up to date.

    Each :meth:`add` flushes the file and rewrites the sidecar, so an interrupted collection keeps every episode
    already written.

    Args:
        path: the ``.h5`` file (created; an existing file is an error unless ``overwrite``).
        env_info: ``{"env_id", "env_kwargs", "max_episode_steps"}`` for the sidecar.
        embodiment: the embodiment layout (``Embodiment.layout()``).
        compression: gzip level for images (4 compresses rendered frames ~10x at little CPU cost).
    """

    def __init__(self, path: str | Path, env_info: dict, embodiment: dict, overwrite: bool = False,
                 compression: int = 4):
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} exists; pass overwrite=True (--overwrite) to replace it")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = h5py.File(self.path, "w")
        self._file.attrs["format"] = FORMAT
        self._file.attrs["schema_version"] = SCHEMA_VERSION
        self._file.attrs["embodiment"] = json.dumps(embodiment)
        self._compression = compression
        self._sidecar = {"format": FORMAT, "schema_version": SCHEMA_VERSION, "env_info": env_info,
                         "embodiment": embodiment, "episodes": []}

    def add(self, episode: Episode) -> int:
        """Validate and write one episode; returns its index."""
        i = len(self._sidecar["episodes"])
        episode.validate(where=f"{self.path} episode {i}")
        g = self._file.create_group(f"traj_{i}")
        obs = g.create_group("obs")
        obs.create_dataset("state", data=episode.state.astype(np.float32))
        for name in ("head_rgb", "wrist_rgb"):
            img = getattr(episode, name)
            if img is not None:
                obs.create_dataset(name, data=img, compression="gzip", compression_opts=self._compression,
                                   chunks=(1, *img.shape[1:]))
        T = episode.num_steps
        g.create_dataset("actions", data=episode.actions.astype(np.float32))
        g.create_dataset("success", data=np.asarray(episode.success, dtype=bool))
        for name, dtype in (("terminated", bool), ("truncated", bool), ("rewards", np.float32)):
            val = getattr(episode, name)
            g.create_dataset(name, data=np.zeros(T, dtype) if val is None else np.asarray(val, dtype))
        g.create_dataset("ee_pose_base", data=episode.ee_pose_base.astype(np.float64))
        g.create_dataset("base_pose", data=episode.base_pose.astype(np.float64))
        g.attrs["instruction"] = episode.instruction
        g.attrs["task"] = episode.task
        g.attrs["meta"] = json.dumps(episode.meta)
        self._file.flush()
        self._sidecar["episodes"].append({
            "episode_id": i, "episode_seed": episode.meta.get("seed"), "success": episode.is_success,
            "elapsed_steps": T, "instruction": episode.instruction, "task": episode.task,
            **{k: v for k, v in episode.meta.items() if k != "seed"},
        })
        sidecar_path(self.path).write_text(json.dumps(self._sidecar, indent=1))
        return i

    def close(self) -> None:
        if self._file.id.valid:
            self._file.close()

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class EpisodeFile:
    """Read a dt_gym episode file; every problem raises :class:`DataFormatError` naming the file and field.

    Example:
        >>> # with EpisodeFile("demos.h5") as f: ep = f.episode(0); print(f.meta["env_info"]["env_id"])
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"episode file not found: {self.path}")
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as e:
            raise DataFormatError(f"{self.path}: not a readable HDF5 file ({e})") from None
        fmt = self._file.attrs.get("format")
        if fmt != FORMAT:
            self._file.close()
            raise DataFormatError(f"{self.path}: attribute 'format' is {fmt!r}, expected {FORMAT!r} (an MS-HAB "
                                  f"file? use dt_gym.data.hdf5.open_episodes)")
        if int(self._file.attrs.get("schema_version", -1)) != SCHEMA_VERSION:
            raise DataFormatError(f"{self.path}: schema_version {self._file.attrs.get('schema_version')} is not "
                                  f"{SCHEMA_VERSION}")
        self.embodiment = json.loads(self._file.attrs["embodiment"])
        side = sidecar_path(self.path)
        self.meta = json.loads(side.read_text()) if side.is_file() else {}
        self._keys = sorted((k for k in self._file if k.startswith("traj_")), key=lambda k: int(k[5:]))

    def __len__(self) -> int:
        return len(self._keys)

    def _read(self, g: h5py.Group, name: str, where: str) -> np.ndarray:
        if name not in g:
            raise DataFormatError(f"{self.path}: {where} has no dataset {name!r}")
        return g[name][()]

    def episode(self, i: int, images: bool = True) -> Episode:
        """Episode ``i``; ``images=False`` skips decoding the camera frames."""
        if not 0 <= i < len(self):
            raise IndexError(f"{self.path}: episode {i} out of range ({len(self)} episodes)")
        key = self._keys[i]
        g = self._file[key]
        if "obs" not in g:
            raise DataFormatError(f"{self.path}: {key} has no 'obs' group")
        obs = g["obs"]
        arrays = {name: self._read(g, name, key) for name in _STEP_ARRAYS + _POSE_ARRAYS}
        ep = Episode(
            state=self._read(obs, "state", f"{key}/obs"),
            head_rgb=obs["head_rgb"][()] if images and "head_rgb" in obs else None,
            wrist_rgb=obs["wrist_rgb"][()] if images and "wrist_rgb" in obs else None,
            instruction=str(g.attrs.get("instruction", "")),
            task=str(g.attrs.get("task", "")),
            meta=json.loads(g.attrs.get("meta", "{}")),
            **arrays,
        )
        return ep.validate(where=f"{self.path}:{key}")

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self.episode(i)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> EpisodeFile:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_episodes(path: str | Path, images: bool = True) -> list[Episode]:
    """Load every episode of a dt_gym file or of an MS-HAB demo file (detected by its layout)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"episode file not found: {path}")
    with h5py.File(path, "r") as f:
        is_ours = f.attrs.get("format") == FORMAT
    if not is_ours:
        from dt_gym.data import mshab_format

        return list(mshab_format.read_mshab_h5(path, images=images))
    with EpisodeFile(path) as f:
        return [f.episode(i, images=images) for i in range(len(f))]
