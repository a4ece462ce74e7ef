"""Episode files: one HDF5 group per episode, laid out like ManiSkill / MS-HAB demos, plus a JSON sidecar.

Layout (``T`` actions, ``T + 1`` observations)::

    FILE.h5  attrs: format="dt_gym.episodes", schema_version, embodiment (JSON layout)
      traj_<i>/obs/<view>        (T+1, H, W, 3) uint8  one per camera view, e.g. head_rgb and wrist_rgb
                                 (gzip; absent for state-only recordings)
      traj_<i>/obs/state         (T+1, S) float32
      traj_<i>/actions           (T, A) float32   normalized env actions
      traj_<i>/success, terminated, truncated   (T,) bool;  rewards (T,) float32
      traj_<i>/ee_pose_base      (T+1, 7) float64 EE pose in the instantaneous base frame (w, x, y, z quats)
      traj_<i>/base_pose         (T+1, 3) float64 planar odometry (x, y, yaw)
      traj_<i>/labels/{actions, ee_pose_base, base_pose, valid}   (T, H, ...) the expert's chunk from every visited
                                 state of a relabelled rollout (optional; dt_gym.data.labels)
      traj_<i> attrs: instruction, task, meta (JSON)
    FILE.json  {"format", "schema_version", "env_info": {"env_id", "env_kwargs", "max_episode_steps"},
                "embodiment", "episodes": [{"episode_id", "episode_seed", "success", "elapsed_steps",
                "instruction", "task", ...}]}

Files recorded in MS-HAB's own layout (``traj_<i>/obs/agent/...``) are read through
:mod:`dt_gym.data.mshab_format` by :func:`open_episodes`. Every dataset is written with HDF5's Fletcher-32
checksum, so a flipped byte anywhere in the data fails the read instead of returning wrong numbers; every read
goes through :mod:`dt_gym.data.h5read`, so a damaged file raises :class:`DataFormatError` naming the file, the
episode group and the dataset.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import resource
import shutil
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np

from dt_gym.data.episode import DataFormatError, Episode
from dt_gym.data.h5read import episode_keys, group, has, member_names, open_h5, read_array, read_attr, read_json_attr
from dt_gym.data.labels import read_labels, write_labels
from dt_gym.embodiment import EMBODIMENTS, Embodiment, get_embodiment, resolve_embodiment
from dt_gym.safe_io import atomic_write_text, exclusive_lock, is_disk_full

__all__ = ["FORMAT", "SCHEMA_VERSION", "EpisodeWriter", "EpisodeFile", "open_episodes", "sidecar_path",
           "check_output_file", "file_layout", "file_embodiment", "DiskFullError", "disk_room",
           "readable_episodes"]

FORMAT = "dt_gym.episodes"
SCHEMA_VERSION = 1
_OBS_ARRAYS = ("state", "head_rgb", "wrist_rgb")
_STEP_ARRAYS = ("actions", "success", "terminated", "truncated", "rewards")
_POSE_ARRAYS = ("ee_pose_base", "base_pose")


def sidecar_path(path: str | Path) -> Path:
    return Path(path).with_suffix(".json")


def check_output_file(path: str | Path, overwrite: bool = False) -> Path:
    """Check that an episode file can be written at ``path`` (an existing file only with ``overwrite``), before
    any work: ``FileExistsError``, ``IsADirectoryError``, ``NotADirectoryError`` or ``PermissionError`` naming it."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory; give the path of the .h5 file to write")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True (--overwrite) to replace it")
    parent = path.parent
    while not parent.exists():  # the writer creates missing folders: the first existing one must be writable
        parent = parent.parent
    if not parent.is_dir():
        raise NotADirectoryError(f"cannot write {path}: {parent} is a file, not a directory")
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise PermissionError(f"cannot write {path}: no write permission for {path if path.exists() else parent}")
    return path


class DiskFullError(OSError):
    """No room for the next episode; the file holds the episodes before it (``held``), each complete."""

    def __init__(self, path: Path, index: int, held: int | None, need: int | None = None, room: int | None = None):
        self.path, self.index, self.held = Path(path), index, held
        why = (f"about {_size(need)} needed, {_size(room)} left" if need is not None else
               "the disk filled while writing it")
        holds = f"holds {held} complete episodes" if held is not None else "could not be read back"
        super().__init__(errno.ENOSPC, f"no room for episode {index} of {path} ({why}); the file {holds}: free "
                                       f"space, then record the rest into another file")


def _size(n: int) -> str:
    return f"{n / 2**20:.1f} MB" if n >= 2**20 else f"{n / 2**10:.0f} KB"


def disk_room(path: str | Path) -> int | None:
    """Bytes that may still be written to ``path``: free disk space and the file-size limit (``ulimit -f``,
    counted from the file's current size), whichever is smaller; ``None`` if neither can be read."""
    path = Path(path)
    rooms = []
    with contextlib.suppress(OSError):
        rooms.append(shutil.disk_usage(path.parent if not path.exists() else path).free)
    soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if soft != resource.RLIM_INFINITY:
        rooms.append(max(0, soft - (path.stat().st_size if path.exists() else 0)))
    return min(rooms) if rooms else None


def readable_episodes(path: str | Path) -> int | None:
    """How many episodes a reader finds complete in ``path`` (``None`` if the file cannot be opened)."""
    try:
        f = EpisodeFile(path)
    except (DataFormatError, OSError):
        return None
    with f:
        for n in range(len(f)):
            try:
                f.episode(n)
            except (DataFormatError, OSError):
                return n
        return len(f)


def _checked(data: np.ndarray) -> dict:
    """Dataset options: a Fletcher-32 checksum on every non-empty dataset (detects flipped bytes on read)."""
    return {"data": data, "fletcher32": True} if data.size else {"data": data}


class EpisodeWriter:
    """Append episodes to an HDF5 file and keep its JSON sidecar up to date.

    Each :meth:`add` flushes the file and rewrites the sidecar, so an interrupted collection keeps every episode
    already written. The writer holds an exclusive lock on ``.<name>.lock`` beside ``path`` while open: a second
    writer of the same file is refused at once (:class:`~dt_gym.safe_io.OutputLockedError`) instead of both
    corrupting it. Before each episode it reserves the disk space the episode can take (a full disk or
    ``ulimit -f`` fails the reservation, not a write HDF5 could not survive): one that may not fit is not
    started, the file is closed with every complete episode, and :class:`DiskFullError` says how many it holds.

    Args:
        path: the ``.h5`` file (created; an existing file is an error unless ``overwrite``).
        env_info: ``{"env_id", "env_kwargs", "max_episode_steps"}`` for the sidecar.
        embodiment: the whole embodiment (``Embodiment.to_json()``), so the file describes its robot.
        compression: gzip level for images (4 compresses rendered frames ~10x at little CPU cost).
    """

    def __init__(self, path: str | Path, env_info: dict, embodiment: dict, overwrite: bool = False,
                 compression: int = 4, lock: bool = True):
        self.path = check_output_file(path, overwrite)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = contextlib.ExitStack()
        if lock:  # the caller may hold the lock itself (collect takes it before any work)
            self._lock.enter_context(exclusive_lock(self.path, "episode file"))
        try:
            self._file = h5py.File(self.path, "w")
        except BaseException:
            self._lock.close()
            raise
        self._file.attrs["format"] = FORMAT
        self._file.attrs["schema_version"] = SCHEMA_VERSION
        self._file.attrs["embodiment"] = json.dumps(embodiment)
        self._compression = compression
        self._sidecar = {"format": FORMAT, "schema_version": SCHEMA_VERSION, "env_info": env_info,
                         "embodiment": embodiment, "episodes": []}

    def __len__(self) -> int:
        """Episodes written so far."""
        return len(self._sidecar["episodes"])

    def add(self, episode: Episode) -> int:
        """Validate and write one episode; returns its index. All or nothing: an error or Ctrl-C while writing
        removes the half-written group, so the file never holds a partial episode."""
        i = len(self)
        episode.validate(where=f"{self.path} episode {i}")
        self._check_room(episode, i)
        g = self._file.create_group(f"traj_{i}")
        try:
            self._write(g, episode)
        except BaseException:
            del self._file[f"traj_{i}"]
            raise
        self._file.flush()
        self._sidecar["episodes"].append({
            "episode_id": i, "episode_seed": episode.meta.get("seed"), "success": episode.is_success,
            "elapsed_steps": episode.num_steps, "instruction": episode.instruction, "task": episode.task,
            **{k: v for k, v in episode.meta.items() if k != "seed"},
        })
        atomic_write_text(sidecar_path(self.path), json.dumps(self._sidecar, indent=1))
        return i

    def _check_room(self, episode: Episode, i: int) -> None:
        """Reserve the disk blocks the episode can take (its uncompressed size plus slack, ``posix_fallocate``
        past the end of the file) before HDF5 writes any of it. HDF5 cannot survive a failed write (its handle
        then crashes the process when freed), so an episode that may not fit is never started: the file is
        closed whole with its ``i`` episodes and :class:`DiskFullError` says so. The reserved tail is zeros past
        HDF5's end of allocation, which readers ignore and the next close trims."""
        need = sum(np.asarray(v).nbytes for v in (episode.state, episode.actions, episode.ee_pose_base,
                                                  episode.base_pose, *episode.images.values()) if v is not None)
        need += episode.labels.nbytes() if episode.labels is not None else 0
        need = int(need * 1.1) + (64 << 10)  # + HDF5's own headers and the chunk indexes
        size = self.path.stat().st_size
        fd = os.open(self.path, os.O_WRONLY)
        try:
            os.posix_fallocate(fd, size, need)
        except OSError as e:
            if not is_disk_full(e):
                raise
            with contextlib.suppress(OSError):
                os.ftruncate(fd, size)  # give back what a partial reservation took
            os.close(fd)
            fd = None
            room = disk_room(self.path)
            self.close()
            raise DiskFullError(self.path, i, i, need=need, room=room if room is not None else 0) from None
        finally:
            if fd is not None:
                os.close(fd)

    def _write(self, g: h5py.Group, episode: Episode) -> None:
        obs = g.create_group("obs")
        obs.create_dataset("state", **_checked(episode.state.astype(np.float32)))
        for name, img in episode.images.items():  # one dataset per camera view, named as the view
            if img is not None:
                obs.create_dataset(name, **_checked(img), compression="gzip", compression_opts=self._compression,
                                   chunks=(1, *img.shape[1:]))
        T = episode.num_steps
        g.create_dataset("actions", **_checked(episode.actions.astype(np.float32)))
        g.create_dataset("success", **_checked(np.asarray(episode.success, dtype=bool)))
        for name, dtype in (("terminated", bool), ("truncated", bool), ("rewards", np.float32)):
            val = getattr(episode, name)
            g.create_dataset(name, **_checked(np.zeros(T, dtype) if val is None else np.asarray(val, dtype)))
        g.create_dataset("ee_pose_base", **_checked(episode.ee_pose_base.astype(np.float64)))
        g.create_dataset("base_pose", **_checked(episode.base_pose.astype(np.float64)))
        if episode.labels is not None:
            write_labels(g, episode.labels, _checked)
        g.attrs["instruction"] = episode.instruction
        g.attrs["task"] = episode.task
        g.attrs["meta"] = json.dumps(episode.meta)

    def close(self) -> None:
        try:
            if self._file.id.valid:
                self._file.close()
        finally:
            self._lock.close()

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
        self._file = open_h5(self.path)
        try:
            self._check_header()
            self._keys = episode_keys(self._file, self.path)
            self.meta = _read_sidecar(self.path)
        except BaseException:
            self._file.close()
            raise

    def _check_header(self) -> None:
        fmt = read_attr(self._file, "format", self.path, None)
        if fmt != FORMAT:
            raise DataFormatError(f"{self.path}: attribute 'format' is {fmt!r}, expected {FORMAT!r} (an MS-HAB "
                                  f"file? use dt_gym.data.hdf5.open_episodes)")
        version = read_attr(self._file, "schema_version", self.path, None)
        if version is None or not np.isscalar(version) or str(version) != str(SCHEMA_VERSION):
            raise DataFormatError(f"{self.path}: attribute 'schema_version' is {version!r}, this dt_gym reads "
                                  f"{SCHEMA_VERSION}")
        self.embodiment = read_json_attr(self._file, "embodiment", self.path)
        if not isinstance(self.embodiment, dict):
            raise DataFormatError(f"{self.path}: attribute 'embodiment' must be a JSON object (the embodiment "
                                  f"layout), got a {type(self.embodiment).__name__}")

    def __len__(self) -> int:
        return len(self._keys)

    def episode(self, i: int, images: bool = True) -> Episode:
        """Episode ``i``; ``images=False`` skips decoding the camera frames."""
        if not self._file.id.valid:
            raise ValueError(f"{self.path}: the EpisodeFile is closed; open it again (with EpisodeFile(path) as f: "
                             f"...) to read episodes")
        if not 0 <= i < len(self):
            raise IndexError(f"{self.path}: episode {i} out of range ({len(self)} episodes)")
        key = self._keys[i]
        g = group(self._file, key, self.path)
        obs = group(g, "obs", self.path)
        arrays = {name: read_array(g, name, self.path) for name in _STEP_ARRAYS + _POSE_ARRAYS}
        views = [name for name in member_names(obs, self.path) if name != "state"] if images else []
        cams = {name: read_array(obs, name, self.path) for name in views}
        meta = read_json_attr(g, "meta", self.path, {})
        if not isinstance(meta, dict):
            raise DataFormatError(f"{self.path}: attribute 'meta' of {key} must be a JSON object, got "
                                  f"{type(meta).__name__}")
        ep = Episode(
            state=read_array(obs, "state", self.path), images=cams,
            instruction=str(read_attr(g, "instruction", self.path, "")),
            task=str(read_attr(g, "task", self.path, "")),
            meta=meta, labels=read_labels(g, self.path),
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


def _read_sidecar(path: Path) -> dict:
    """The JSON sidecar of ``path`` (``{}`` when there is none); broken JSON names the sidecar."""
    side = sidecar_path(path)
    if not side.is_file():
        return {}
    try:
        meta = json.loads(side.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DataFormatError(f"{side}: the sidecar of {path.name} is not valid JSON ({e}); delete it (the .h5 file "
                              f"does not need it) or record the file again") from None
    if not isinstance(meta, dict):
        raise DataFormatError(f"{side}: the sidecar of {path.name} must hold a JSON object, got "
                              f"{type(meta).__name__}")
    return meta


def file_layout(f: h5py.File, path: str | Path) -> str:
    """``"dt_gym"`` (attribute ``format``) or ``"mshab"`` (``traj_<i>/obs/agent/...``); anything else, e.g. our
    layout without its ``format`` attribute, is a :class:`DataFormatError` saying what the file looks like."""
    path = Path(path)
    fmt = read_attr(f, "format", path, None)
    if fmt == FORMAT:
        return "dt_gym"
    if fmt is not None:
        raise DataFormatError(f"{path}: attribute 'format' is {fmt!r}; dt_gym reads {FORMAT!r} files and MS-HAB demo "
                              f"files (which have no 'format' attribute)")
    keys = episode_keys(f, path)
    if not keys:
        raise DataFormatError(f"{path}: neither a dt_gym episode file (no 'format' attribute) nor an MS-HAB demo "
                              f"file (no traj_<i> groups)")
    obs = group(group(f, keys[0], path), "obs", path)
    if has(obs, "agent", path):
        return "mshab"
    if has(obs, "state", path):
        raise DataFormatError(f"{path}: has dt_gym's episode layout ({keys[0]}/obs/state) but no 'format' attribute "
                              f"(expected {FORMAT!r}): not written by dt_gym's EpisodeWriter, or its file attributes "
                              f"were lost; record it again with dt-gym collect")
    raise DataFormatError(f"{path}: neither a dt_gym episode file (no 'format' attribute) nor an MS-HAB demo file "
                          f"(no {keys[0]}/obs/agent)")


def file_embodiment(path: str | Path) -> Embodiment:
    """The embodiment an episode file was recorded with, checked against the layout it stores (MS-HAB files are
    Fetch by construction)."""
    path = Path(path)
    with open_h5(path) as f:
        layout = file_layout(f, path)
    if layout == "mshab":
        return get_embodiment("fetch_mshab")
    with EpisodeFile(path) as ef:
        stored = ef.embodiment
    name = stored.get("name")
    if not Embodiment.is_full_json(stored) and (not isinstance(name, str) or name not in EMBODIMENTS):
        raise DataFormatError(f"{path}: attribute 'embodiment' names {name!r}, which this dt_gym does not know "
                              f"(known: {sorted(EMBODIMENTS)}) and does not describe it in full")
    try:
        return resolve_embodiment(stored, name)
    except (ValueError, KeyError) as e:
        raise DataFormatError(f"{path}: attribute 'embodiment': {e}") from None


def open_episodes(path: str | Path, images: bool = True) -> list[Episode]:
    """Load every episode of a dt_gym file or of an MS-HAB demo file (detected by its layout)."""
    path = Path(path)
    with open_h5(path) as f:
        layout = file_layout(f, path)
    if layout == "mshab":
        from dt_gym.data import mshab_format

        return list(mshab_format.read_mshab_h5(path, images=images))
    with EpisodeFile(path) as f:
        return [f.episode(i, images=images) for i in range(len(f))]
