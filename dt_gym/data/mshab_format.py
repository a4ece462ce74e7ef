"""MS-HAB's demonstration file layout: a writer and a reader mapping it to :class:`dt_gym.data.episode.Episode`.

MS-HAB (``mshab/envs/wrappers/record.py``) records one HDF5 group per episode plus a JSON sidecar::

    traj_<i>/obs/agent/qpos                 (T+1, 12) float32   Fetch joints without the 3 virtual base joints
    traj_<i>/obs/agent/qvel                 (T+1, 12) float32
    traj_<i>/obs/extra/tcp_pose_wrt_base    (T+1, 7)  float32   gripper pose in the base frame, (w, x, y, z)
    traj_<i>/obs/extra/obj_pose_wrt_base    (T+1, 7)  float32
    traj_<i>/obs/extra/goal_pos_wrt_base    (T+1, 3)  float32
    traj_<i>/obs/extra/is_grasped           (T+1,)    bool
    traj_<i>/obs/sensor_data/fetch_head/rgb (T+1, H, W, 3) uint8 (gzip), likewise fetch_hand (depth optional)
    traj_<i>/actions (T, 13) float32; terminated, truncated, success, fail (T,) bool; rewards (T,) float32
    FILE.json: {"env_info": {"env_id", "env_kwargs", "max_episode_steps"}, "source_type", "source_desc",
                "episodes": [{"episode_id", "episode_seed", "control_mode", "elapsed_steps", "success_once",
                              "success_at_end", "fail", ...}]}

Our writer adds ``traj_<i>/obs/extra/base_pose`` (T+1, 3) float64, the base odometry ``(x, y, yaw)`` (world
frame of the recorded scene), and the instruction / task / meta as group attributes; files from MS-HAB itself have
neither. For those the reader reconstructs ``base_pose`` by integrating the commanded base channels (forward
velocity + yaw rate, unicycle; :func:`dt_gym.geometry.integrate_planar_twist` with Fetch's layout) from
``(0, 0, 0)``. That is an approximation: it ignores the base's velocity lag and any contact, so it drifts from the
true odometry over an episode (``meta["base_pose_source"]`` says which one an episode has).

Mapping to :class:`Episode`: ``state`` is the 42-D concatenation in :data:`dt_gym.embodiment.FETCH` ``state_names``
order, ``head_rgb`` / ``wrist_rgb`` come from ``fetch_head`` / ``fetch_hand``, ``ee_pose_base`` is
``tcp_pose_wrt_base`` (SAPIEN's quaternion order is already ``(w, x, y, z)``), and ``fail`` goes to
``meta["fail"]``. Every problem raises :class:`DataFormatError` naming the file and the field.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import h5py
import numpy as np

from dt_gym.data.episode import DataFormatError, Episode
from dt_gym.data.h5read import episode_keys, has, open_h5, read_array, read_attr, read_json_attr
from dt_gym.data.h5read import group as h5_group
from dt_gym.embodiment import FETCH
from dt_gym.geometry import integrate_planar_twist

__all__ = ["MSHAB_STATE_FIELDS", "MSHABEpisodeWriter", "write_mshab_h5", "read_mshab_h5"]

# (group, dataset, width) in the order of FETCH.state_names: qpos 12, qvel 12, tcp 7, obj 7, goal 3, grasp 1
MSHAB_STATE_FIELDS = (("agent", "qpos", 12), ("agent", "qvel", 12), ("extra", "tcp_pose_wrt_base", 7),
                      ("extra", "obj_pose_wrt_base", 7), ("extra", "goal_pos_wrt_base", 3), ("extra", "is_grasped", 1))
_CAMERAS = (("head_rgb", "fetch_head"), ("wrist_rgb", "fetch_hand"))
_STEP_FLAGS = ("terminated", "truncated", "success", "fail")


def _sidecar(path: Path) -> Path:
    return path.with_suffix(".json")


def _fail_flags(ep: Episode) -> np.ndarray:
    """MS-HAB's per-step ``fail``: from ``meta["fail"]`` when recorded, else true only on a last step that ended
    the episode without success (a force-limit termination or the time limit)."""
    T = ep.num_steps
    if "fail" in ep.meta:
        fail = np.asarray(ep.meta["fail"], dtype=bool)
        if fail.shape != (T,):
            raise DataFormatError(f"episode meta['fail'] must have {T} entries, got {fail.shape}")
        return fail
    fail = np.zeros(T, dtype=bool)
    ended = bool((ep.terminated is not None and ep.terminated[-1]) or (ep.truncated is not None and ep.truncated[-1]))
    fail[-1] = ended and not bool(ep.success[-1])
    return fail


class MSHABEpisodeWriter:
    """Write :class:`Episode` s of a Fetch env (42-D state, 13-D actions) in MS-HAB's layout, sidecar included.

    Args:
        path: the ``.h5`` file (an existing file is an error unless ``overwrite``).
        env_info: ``{"env_id", "env_kwargs", "max_episode_steps"}`` for the sidecar.
        source_desc: free text for the sidecar's ``source_desc``.
        compression: gzip level of the images.
    """

    def __init__(self, path: str | Path, env_info: dict, source_desc: str = "", overwrite: bool = False,
                 compression: int = 4):
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} exists; pass overwrite=True to replace it")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = h5py.File(self.path, "w")
        self._compression = compression
        self._sidecar = {"env_info": dict(env_info), "commit_info": {}, "source_type": "dt_gym",
                         "source_desc": source_desc, "episodes": []}

    def add(self, ep: Episode) -> int:
        """Validate and write one episode; returns its index."""
        i = len(self._sidecar["episodes"])
        where = f"{self.path} episode {i}"
        ep.validate(where=where)
        if ep.state.shape[1] != FETCH.state_dim or ep.actions.shape[1] != FETCH.action_dim:
            raise DataFormatError(f"{where}: MS-HAB files hold Fetch episodes (state {FETCH.state_dim}, actions "
                                  f"{FETCH.action_dim}), got state {ep.state.shape[1]}, actions {ep.actions.shape[1]}")
        if not np.allclose(ep.ee_pose_base, ep.state[:, 24:31], atol=1e-5):
            raise DataFormatError(f"{where}: ee_pose_base differs from the state's tcp_pose_wrt_base entries")
        g = self._file.create_group(f"traj_{i}")
        start = 0
        for group, name, width in MSHAB_STATE_FIELDS:
            block = ep.state[:, start:start + width]
            start += width
            data = block[:, 0] > 0.5 if name == "is_grasped" else block.astype(np.float32)
            g.create_dataset(f"obs/{group}/{name}", data=data)
        g.create_dataset("obs/extra/base_pose", data=ep.base_pose.astype(np.float64))
        for key, cam in _CAMERAS:
            img = getattr(ep, key)
            if img is not None:
                g.create_dataset(f"obs/sensor_data/{cam}/rgb", data=img, compression="gzip",
                                 compression_opts=self._compression, chunks=(1, *img.shape[1:]))
        T = ep.num_steps
        g.create_dataset("actions", data=ep.actions.astype(np.float32))
        flags = {"success": np.asarray(ep.success, dtype=bool), "fail": _fail_flags(ep)}
        for name in ("terminated", "truncated"):
            val = getattr(ep, name)
            flags[name] = np.zeros(T, bool) if val is None else np.asarray(val, dtype=bool)
        for name in _STEP_FLAGS:
            g.create_dataset(name, data=flags[name])
        g.create_dataset("rewards", data=np.zeros(T, np.float32) if ep.rewards is None
                         else np.asarray(ep.rewards, np.float32))
        g.attrs["instruction"] = ep.instruction
        g.attrs["task"] = ep.task
        g.attrs["meta"] = json.dumps(ep.meta)
        self._file.flush()
        self._sidecar["episodes"].append({
            "episode_id": i, "episode_seed": ep.meta.get("seed"), "control_mode": "pd_joint_delta_pos",
            "elapsed_steps": T, "success_once": bool(flags["success"].any()),
            "success_at_end": bool(flags["success"][-1]), "fail": bool(flags["fail"][-1]),
            "instruction": ep.instruction, "task": ep.task,
        })
        _sidecar(self.path).write_text(json.dumps(self._sidecar, indent=1))
        return i

    def close(self) -> None:
        if self._file.id.valid:
            self._file.close()

    def __enter__(self) -> MSHABEpisodeWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_mshab_h5(path: str | Path, episodes: Iterable[Episode], env_info: dict, source_desc: str = "",
                   overwrite: bool = False) -> Path:
    """Write ``episodes`` to ``path`` (+ ``path.json``) in MS-HAB's layout; returns the path."""
    with MSHABEpisodeWriter(path, env_info, source_desc=source_desc, overwrite=overwrite) as w:
        for ep in episodes:
            w.add(ep)
    return Path(path)


def _has(f: h5py.File, path: Path, key: str) -> bool:
    """Whether the slash-separated ``key`` exists (every level looked up through the guarded reader)."""
    *groups, name = key.split("/")
    node = f
    for part in groups:
        if not has(node, part, path):
            return False
        node = h5_group(node, part, path)
    return has(node, name, path)


def _dataset(f: h5py.File, path: Path, key: str, shape: tuple, kind: str) -> np.ndarray:
    """``f[key]`` checked against ``shape`` (``None`` = any) and a dtype kind ('f' float, 'b' bool, 'u' uint8)."""
    parent, _, name = key.rpartition("/")
    if not _has(f, path, key):
        raise DataFormatError(f"{path}: missing dataset {key}")
    node = f
    for part in parent.split("/") if parent else ():
        node = h5_group(node, part, path)
    arr = read_array(node, name, path)
    if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
        raise DataFormatError(f"{path}: {key} has shape {arr.shape}, expected {shape}")
    ok = {"f": arr.dtype.kind == "f", "b": arr.dtype.kind in "bui", "u": arr.dtype == np.uint8}[kind]
    if not ok:
        want = {"f": "float", "b": "bool", "u": "uint8"}[kind]
        raise DataFormatError(f"{path}: {key} has dtype {arr.dtype}, expected {want}")
    return arr


def _read_episode(f: h5py.File, path: Path, key: str, images: bool, side: dict | None, task: str | None,
                  instruction: str | None) -> Episode:
    g = h5_group(f, key, path)
    raw = read_array(g, "actions", path)
    if raw.ndim != 2:
        raise DataFormatError(f"{path}: {key}/actions has shape {raw.shape}, expected (T, {FETCH.action_dim})")
    T = raw.shape[0]
    actions = _dataset(f, path, f"{key}/actions", (T, FETCH.action_dim), "f").astype(np.float32)
    parts = []
    for group, name, width in MSHAB_STATE_FIELDS:
        shape = (T + 1,) if name == "is_grasped" else (T + 1, width)
        arr = _dataset(f, path, f"{key}/obs/{group}/{name}", shape, "b" if name == "is_grasped" else "f")
        parts.append(arr.reshape(T + 1, width).astype(np.float32))
    state = np.concatenate(parts, axis=1)
    flags = {name: _dataset(f, path, f"{key}/{name}", (T,), "b").astype(bool) for name in _STEP_FLAGS}
    rewards = (_dataset(f, path, f"{key}/rewards", (T,), "f").astype(np.float32) if _has(f, path, f"{key}/rewards")
               else None)
    cams = {}
    for attr, cam in _CAMERAS:
        k = f"{key}/obs/sensor_data/{cam}/rgb"
        cams[attr] = _dataset(f, path, k, (T + 1, None, None, 3), "u") if images and _has(f, path, k) else None
    meta = read_json_attr(g, "meta", path, {})
    if not isinstance(meta, dict):
        raise DataFormatError(f"{path}: attribute 'meta' of {key} must be a JSON object, got {type(meta).__name__}")
    if _has(f, path, f"{key}/obs/extra/base_pose"):
        base_pose = _dataset(f, path, f"{key}/obs/extra/base_pose", (T + 1, 3), "f").astype(np.float64)
        meta["base_pose_source"] = "recorded"
    else:
        # unicycle integration of the commanded base channels from the origin (approximation, see module doc)
        twists = FETCH.body_twist(actions)
        poses = integrate_planar_twist(np.zeros(3), twists, FETCH.control_dt, substeps=FETCH.base_substeps)
        base_pose = np.concatenate([np.zeros((1, 3)), poses], axis=0)
        meta["base_pose_source"] = "integrated from actions (approximation)"
    meta["fail"] = flags["fail"].tolist()
    if side is not None:
        meta.setdefault("seed", side.get("episode_seed"))
        meta["mshab_sidecar"] = side
    ep = Episode(
        state=state, actions=actions, ee_pose_base=state[:, 24:31].astype(np.float64), base_pose=base_pose,
        success=flags["success"], terminated=flags["terminated"], truncated=flags["truncated"], rewards=rewards,
        head_rgb=cams["head_rgb"], wrist_rgb=cams["wrist_rgb"],
        instruction=instruction if instruction is not None else str(read_attr(g, "instruction", path, "")),
        task=task if task is not None else str(read_attr(g, "task", path, "")),
        meta=meta,
    )
    return ep.validate(where=f"{path}:{key}")


def read_mshab_h5(path: str | Path, images: bool = True, task: str | None = None,
                  instruction: str | None = None) -> list[Episode]:
    """Read every episode of an MS-HAB-layout file (ours or MS-HAB's own) as :class:`Episode` s.

    Args:
        path: the ``.h5`` file; its ``.json`` sidecar is checked when present.
        images: decode the camera frames (``False``: ``head_rgb`` / ``wrist_rgb`` are ``None``).
        task, instruction: override the group attributes (MS-HAB's own files have none, e.g.
            ``task="pick_apple", instruction="Pick up the apple from the fridge."``).

    Raises:
        FileNotFoundError: ``path`` does not exist.
        DataFormatError: the file is not HDF5, a dataset is missing or has the wrong shape / dtype, or the sidecar
            is unreadable or disagrees with the file (message names the file and field).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"MS-HAB episode file not found: {path}")
    side_eps = None
    if _sidecar(path).is_file():
        try:
            side_eps = json.loads(_sidecar(path).read_text())["episodes"]
            if not isinstance(side_eps, list):
                raise TypeError(f"'episodes' is a {type(side_eps).__name__}, not a list")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as e:
            raise DataFormatError(f"{_sidecar(path)}: not an MS-HAB sidecar ({type(e).__name__}: {e})") from None
    with open_h5(path) as f:
        keys = episode_keys(f, path)
        if not keys:
            raise DataFormatError(f"{path}: no traj_<i> groups")
        if side_eps is not None and len(side_eps) != len(keys):
            raise DataFormatError(f"{_sidecar(path)}: lists {len(side_eps)} episodes, {path} holds {len(keys)}")
        return [_read_episode(f, path, k, images, None if side_eps is None else side_eps[i], task, instruction)
                for i, k in enumerate(keys)]
