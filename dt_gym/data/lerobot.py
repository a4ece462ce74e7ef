"""Read LeRobot v3 datasets as dt_gym :class:`~dt_gym.data.episode.Episode` s (natively: no ``lerobot`` install).

A LeRobot v3.0 dataset directory holds::

    meta/info.json                  codebase_version "v3.x", fps, features, chunks_size, data_path, video_path
    meta/tasks.parquet              task_index + the task string (the pandas index column)
    meta/episodes/chunk-*/file-*.parquet   one row per episode: length, tasks, data/{chunk,file}_index,
                                    dataset_{from,to}_index, videos/<key>/{chunk_index,file_index,from,to_timestamp}
    data/chunk-*/file-*.parquet     one row per frame (fixed-size-list vectors), one row group per episode
    videos/<key>/chunk-*/file-*.mp4 every episode of a camera concatenated; frame t of an episode at
                                    from_timestamp + t / fps
    meta/stats.json                 aggregated feature statistics

A :class:`LeRobotMapping` says which features are what for the robot's :class:`~dt_gym.embodiment.Embodiment`:
camera views, the state, the action, and where the world model's labels come from (the EE pose in the base frame:
a feature, or Pinocchio FK of the state's joints; the planar base pose: a feature, or the origin for a fixed
base). LeRobot frame ``t`` is (observation ``t``, action ``t``); a dt_gym episode of ``T`` actions has ``T + 1``
observations, so an ``L``-frame LeRobot episode becomes ``T = L - 1`` actions (the last frame's action, which no
observation follows, is dropped: dt_gym's writer puts a repeat of the last action there).

Every problem is one :class:`~dt_gym.data.episode.DataFormatError` naming the file and the field, before any
episode is returned. Needs ``pyarrow`` and ``av`` (PyAV): ``pip install 'dt-gym[lerobot]'``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from dt_gym.data.episode import DataFormatError, Episode
from dt_gym.embodiment import Embodiment, get_embodiment

__all__ = ["LeRobotMapping", "read_lerobot", "lerobot_info", "MAPPING_FILE", "parse_lerobot_path", "SUPPORTED"]

SUPPORTED = ("v3.0",)  # codebase versions read
MAPPING_FILE = "dt_gym_mapping.json"  # written beside meta/ by dt_gym's exporter; read by default


def _deps():
    try:
        import av  # noqa: F401
        import pyarrow.parquet as pq
    except ImportError as e:
        raise DataFormatError(f"reading LeRobot datasets needs pyarrow and av (PyAV): pip install "
                              f"'dt-gym[lerobot]' ({e})") from None
    return pq


@dataclass
class LeRobotMapping:
    """LeRobot feature names -> dt_gym's episode fields, for one embodiment (a JSON file, see docs/lerobot.md).

    ``embodiment`` names a shipped one or holds a whole one (``Embodiment.to_json()``); ``views`` maps each of its
    ``image_keys`` to a LeRobot camera feature; ``ee_pose`` is a 7-D feature (x, y, z, qw, qx, qy, qz in the base
    frame) or ``"fk"``; ``base_pose`` a 3-D feature (x, y, yaw) or ``"origin"`` (a fixed base); the ``success``,
    ``terminated``, ``truncated`` and ``reward`` features are optional (absent: no success label, recorded as such).
    """

    embodiment: str | dict
    views: dict[str, str]
    state: str = "observation.state"
    action: str = "action"
    ee_pose: str = "fk"
    base_pose: str = "origin"
    success: str | None = "next.success"
    terminated: str | None = "next.done"
    truncated: str | None = "dt_gym.truncated"
    reward: str | None = "next.reward"
    task_names: dict[str, str] = field(default_factory=dict)  # instruction -> dt_gym task name (default: itself)

    def resolve_embodiment(self) -> Embodiment:
        if isinstance(self.embodiment, dict):
            return Embodiment.from_json(self.embodiment)
        return get_embodiment(self.embodiment)

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def load(cls, path: str | Path) -> LeRobotMapping:
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise DataFormatError(f"{path}: no such mapping file (it maps LeRobot features to the embodiment; see "
                                  f"docs/lerobot.md)") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise DataFormatError(f"{path}: not valid JSON ({e})") from None
        fields = set(cls.__dataclass_fields__)
        if not isinstance(d, dict) or set(d) - fields or not {"embodiment", "views"} <= set(d):
            raise DataFormatError(f"{path}: a mapping needs 'embodiment' and 'views' and knows only {sorted(fields)}; "
                                  f"got {sorted(d) if isinstance(d, dict) else type(d).__name__}")
        return cls(**d)


def parse_lerobot_path(spec: str) -> tuple[Path, Path | None]:
    """``"lerobot:DIR"`` or ``"lerobot:DIR#MAPPING.json"`` -> ``(DIR, mapping or None)``."""
    body = spec.removeprefix("lerobot:")
    root, _, mapping = body.partition("#")
    return Path(root), Path(mapping) if mapping else None


def lerobot_info(root: str | Path) -> dict:
    """``meta/info.json`` of the dataset at ``root``, its version checked."""
    info_path = Path(root) / "meta" / "info.json"
    try:
        info = json.loads(info_path.read_text())
    except FileNotFoundError:
        raise DataFormatError(f"{root}: not a LeRobot dataset ({info_path} does not exist)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DataFormatError(f"{info_path}: not valid JSON ({e})") from None
    version = info.get("codebase_version")
    if version not in SUPPORTED:
        raise DataFormatError(f"{info_path}: codebase_version is {version!r}; dt_gym reads LeRobot {SUPPORTED} "
                              f"datasets (convert older ones with LeRobot's convert_dataset_v21_to_v30)")
    for key in ("fps", "features", "data_path"):
        if key not in info:
            raise DataFormatError(f"{info_path}: field {key!r} is missing")
    return info


def _feature(info: dict, name: str | None, what: str, info_path: Path, shape: tuple | None = None) -> dict | None:
    if name is None:
        return None
    feats = info["features"]
    if name not in feats:
        raise DataFormatError(f"{info_path}: feature {name!r} ({what}) is not in the dataset (features: "
                              f"{sorted(feats)})")
    if shape is not None and tuple(feats[name].get("shape", ())) != shape:
        raise DataFormatError(f"{info_path}: feature {name!r} ({what}) has shape {tuple(feats[name]['shape'])}, the "
                              f"embodiment needs {shape}")
    return feats[name]


def _read_parquets(pq, directory: Path) -> list:
    files = sorted(directory.glob("chunk-*/file-*.parquet"))
    if not files:
        raise DataFormatError(f"{directory}: no chunk-*/file-*.parquet files")
    return [(f, pq.read_table(f)) for f in files]


def _tasks(pq, root: Path) -> dict[int, str]:
    path = root / "meta" / "tasks.parquet"
    if not path.is_file():
        raise DataFormatError(f"{path}: missing (the task strings)")
    rows = pq.read_table(path).to_pylist()
    out = {}
    for r in rows:
        text = r.get("task", r.get("__index_level_0__"))
        if "task_index" not in r or text is None:
            raise DataFormatError(f"{path}: rows need 'task_index' and the task string, got {sorted(r)}")
        out[int(r["task_index"])] = str(text)
    return out


def _decode_video(path: Path, fps: float, info_path: Path, key: str) -> tuple[np.ndarray, np.ndarray]:
    """Every frame of an mp4 and its time in seconds: ``(frames (F, H, W, 3) uint8, times (F,))``."""
    import av

    if not path.is_file():
        raise DataFormatError(f"{path}: missing (the video of {key})")
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            rate = float(stream.average_rate or stream.guessed_rate or 0)
            if rate and abs(rate - fps) > 1e-3 * fps:
                raise DataFormatError(f"{path}: the video runs at {rate:g} fps, {info_path} says fps = {fps:g}")
            frames, times = [], []
            for frame in container.decode(stream):
                frames.append(frame.to_ndarray(format="rgb24"))
                times.append(float(frame.pts * stream.time_base) if frame.pts is not None else len(times) / fps)
    except av.error.FFmpegError as e:
        raise DataFormatError(f"{path}: cannot decode the video ({e})") from None
    return np.stack(frames) if frames else np.zeros((0, 1, 1, 3), np.uint8), np.asarray(times)


def _frames_at(video: tuple[np.ndarray, np.ndarray], start: float, n: int, fps: float, path: Path,
               episode: int) -> np.ndarray:
    """Frames ``start + t / fps`` for ``t < n``, each the decoded frame within half a frame period."""
    frames, times = video
    want = start + np.arange(n) / fps
    if len(times) == 0:
        raise DataFormatError(f"{path}: no frames (episode {episode} needs {n})")
    idx = np.clip(np.searchsorted(times, want - 0.5 / fps), 0, len(times) - 1)
    bad = np.abs(times[idx] - want) > 0.5 / fps
    if bad.any():
        t = int(np.flatnonzero(bad)[0])
        raise DataFormatError(f"{path}: episode {episode} needs {n} frames from {start:.3f} s, but the video has "
                              f"none at {want[t]:.3f} s (it ends at {times[-1]:.3f} s): the video is shorter than "
                              f"the episode index says")
    return frames[idx]


def _column(cache: dict, path: Path, table, name: str) -> np.ndarray:
    """Column ``name`` of a data file as numpy, ``(N,)`` or ``(N, D)`` for fixed-size lists (read once per file)."""
    key = (path, name)
    if key not in cache:
        if name not in table.column_names:
            raise DataFormatError(f"{path}: column {name!r} is missing (columns: {table.column_names})")
        col = table.column(name).combine_chunks()
        width = getattr(col.type, "list_size", None)
        if width is not None:
            cache[key] = np.asarray(col.flatten().to_numpy(zero_copy_only=False)).reshape(len(col), width)
        else:
            cache[key] = np.asarray(col.to_numpy(zero_copy_only=False))
    return cache[key]


def read_lerobot(root: str | Path, mapping: LeRobotMapping | str | Path | None = None,
                 images: bool = True) -> list[Episode]:
    """The episodes of the LeRobot v3 dataset at ``root`` as dt_gym episodes (``mapping``: a
    :class:`LeRobotMapping`, its JSON file, or ``None`` for ``root/dt_gym_mapping.json``)."""
    pq = _deps()
    root = Path(root)
    info = lerobot_info(root)
    info_path = root / "meta" / "info.json"
    if mapping is None:
        mapping = root / MAPPING_FILE
    if not isinstance(mapping, LeRobotMapping):
        mapping = LeRobotMapping.load(mapping)
    emb = mapping.resolve_embodiment()
    fps = float(info["fps"])
    missing_views = [v for v in emb.image_keys if v not in mapping.views]
    if missing_views:
        raise DataFormatError(f"mapping: views {missing_views} of embodiment {emb.name!r} map to no LeRobot feature")
    _feature(info, mapping.state, "state", info_path, (emb.state_dim,))
    _feature(info, mapping.action, "action", info_path, (emb.action_dim,))
    for view, key in mapping.views.items():
        f = _feature(info, key, f"camera view {view}", info_path)
        if f.get("dtype") not in ("video", "image"):
            raise DataFormatError(f"{info_path}: feature {key!r} (view {view}) has dtype {f.get('dtype')!r}, not video")
    if mapping.ee_pose != "fk":
        _feature(info, mapping.ee_pose, "EE pose in the base frame", info_path, (7,))
    if mapping.base_pose != "origin":
        _feature(info, mapping.base_pose, "planar base pose", info_path, (3,))
    elif emb.base_model != "fixed":
        raise DataFormatError(f"mapping: embodiment {emb.name!r} has a {emb.base_model} base, so the world model needs "
                              f"its planar base pose (x, y, yaw) per frame: map 'base_pose' to such a feature (from "
                              f"odometry); 'origin' is only for a fixed base")
    optional = {k: getattr(mapping, k) if getattr(mapping, k) in info["features"] else None
                for k in ("success", "terminated", "truncated", "reward")}
    tasks = _tasks(pq, root)
    episodes_meta = [r for _, t in _read_parquets(pq, root / "meta" / "episodes") for r in t.to_pylist()]
    data = {}
    fk = None
    if mapping.ee_pose == "fk":
        from dt_gym.models.world_models.fk import AnalyticalFKModel

        fk = AnalyticalFKModel(embodiment=emb)
    videos: dict[tuple, tuple] = {}
    columns: dict[tuple, np.ndarray] = {}
    out = []
    for meta in sorted(episodes_meta, key=lambda r: r["episode_index"]):
        e = int(meta["episode_index"])
        path = root / info["data_path"].format(chunk_index=int(meta["data/chunk_index"]),
                                               file_index=int(meta["data/file_index"]))
        if path not in data:
            if not path.is_file():
                raise DataFormatError(f"{path}: missing (data of episode {e})")
            data[path] = pq.read_table(path)
        table = data[path]
        rows = np.flatnonzero(_column(columns, path, table, "episode_index") == e)
        n = len(rows)
        if n != int(meta["length"]) or n < 2:
            raise DataFormatError(f"{path}: episode {e} has {n} frames, meta/episodes says {meta['length']} (at "
                                  f"least 2 needed)")

        def col(name, rows=rows, table=table, path=path):
            return _column(columns, path, table, name)[rows]

        state, action = col(mapping.state).astype(np.float32), col(mapping.action).astype(np.float32)
        order = np.argsort(col("frame_index"))
        state, action = state[order], action[order]
        if fk is not None:
            ee = fk.ee_from_state(state.astype(np.float64))
        else:
            ee = col(mapping.ee_pose)[order].astype(np.float64)
        base = np.zeros((n, 3)) if mapping.base_pose == "origin" else col(mapping.base_pose)[order].astype(np.float64)
        cams = {}
        if images:
            for view, key in mapping.views.items():
                vpath = root / info["video_path"].format(video_key=key,
                                                         chunk_index=int(meta[f"videos/{key}/chunk_index"]),
                                                         file_index=int(meta[f"videos/{key}/file_index"]))
                if vpath not in videos:
                    videos[vpath] = _decode_video(vpath, fps, info_path, key)
                cams[view] = _frames_at(videos[vpath], float(meta[f"videos/{key}/from_timestamp"]), n, fps, vpath, e)
        step = {k: None if v is None else col(v)[order][: n - 1] for k, v in optional.items()}
        task_idx = col("task_index")[order]
        instruction = tasks.get(int(task_idx[0]))
        if instruction is None:
            raise DataFormatError(f"{path}: episode {e} has task_index {int(task_idx[0])}, which meta/tasks.parquet "
                                  f"lacks")
        out.append(Episode(
            state=state, images=cams, ee_pose_base=ee, base_pose=base, actions=action[: n - 1],
            success=np.zeros(n - 1, bool) if step["success"] is None else step["success"].astype(bool).reshape(-1),
            terminated=None if step["terminated"] is None else step["terminated"].astype(bool).reshape(-1),
            truncated=None if step["truncated"] is None else step["truncated"].astype(bool).reshape(-1),
            rewards=None if step["reward"] is None else step["reward"].astype(np.float32).reshape(-1),
            instruction=instruction, task=mapping.task_names.get(instruction, instruction),
            meta={"seed": None, "source": "lerobot", "lerobot_episode": e,
                  "success_known": step["success"] is not None},
        ).validate(where=f"{path} episode {e}"))
    return out
