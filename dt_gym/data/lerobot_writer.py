"""Write dt_gym episodes as a LeRobot v3 dataset (``dt-gym export --to lerobot``, ``dt-gym collect --format
lerobot``), natively: pyarrow for the parquet files, PyAV for the videos.

Layout written (one chunk, one data file and one video file per camera: what LeRobot's own writer makes for a
dataset under its size limits)::

    meta/info.json, meta/tasks.parquet, meta/stats.json, meta/episodes/chunk-000/file-000.parquet,
    data/chunk-000/file-000.parquet (one row group per episode), videos/<key>/chunk-000/file-000.mp4,
    dt_gym_mapping.json (how dt_gym reads it back: :class:`~dt_gym.data.lerobot.LeRobotMapping`)

Features: ``observation.state``, ``action``, one ``observation.images.<view>`` video per camera view, and dt_gym's
labels ``observation.ee_pose_base`` (7), ``observation.base_pose`` (3), ``next.success``, ``next.done`` (the
env's termination), ``dt_gym.truncated``, ``next.reward``. An episode of ``T`` actions is ``T + 1`` frames; the last
frame's action repeats the last action (LeRobot has an action per frame) and the reader drops it again, so the
round trip gives the same actions, states and labels exactly, and images within the video codec's loss.

Video codec: AV1 (``libsvtav1``, LeRobot's default) where this PyAV build can encode it, else H.264; recorded in
``info.json``. Output is written to a temporary directory beside ``out`` and renamed into place when complete, so
a failure leaves nothing half-written.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from dt_gym.data.episode import DataFormatError, Episode
from dt_gym.data.lerobot import MAPPING_FILE, LeRobotMapping, _deps
from dt_gym.embodiment import Embodiment

__all__ = ["write_lerobot", "pick_codec"]


def pick_codec(preferred: str = "auto") -> str:
    """``"libsvtav1"`` if this PyAV build encodes AV1 (LeRobot's default), else ``"h264"`` (``libx264``)."""
    import av

    candidates = ["libsvtav1", "h264"] if preferred == "auto" else [preferred]
    for name in candidates:
        try:
            av.codec.Codec(name, "w")
            return name
        except (av.error.FFmpegError, ValueError, av.codec.codec.UnknownCodecError):
            continue
    raise DataFormatError(f"this PyAV build encodes none of {candidates}")


def _encode(frames: list[np.ndarray], path: Path, fps: int, codec: str, crf: int) -> None:
    import os

    import av

    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its whole configuration to stderr otherwise (1: errors)
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    if h % 2 or w % 2:
        raise DataFormatError(f"{path}: yuv420p video needs an even image size, got {h}x{w}")
    with av.open(str(path), "w") as container:
        stream = container.add_stream(codec, rate=fps)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        stream.options = {"crf": str(crf), "g": "2"}
        for img in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def _stats(x: np.ndarray) -> dict:
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    return {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
            "std": x.std(0).tolist(), "count": [len(x)]}


def write_lerobot(episodes: list[Episode], out: str | Path, embodiment: Embodiment, fps: int | None = None,
                  codec: str = "auto", crf: int = 10, overwrite: bool = False) -> Path:
    """Write ``episodes`` (all of one embodiment and image size) as a LeRobot v3 dataset directory ``out``."""
    import pyarrow as pa

    pq = _deps()
    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass overwrite=True (--overwrite) to replace it")
    if not episodes:
        raise DataFormatError("write_lerobot: no episodes to write")
    fps = int(fps or round(1.0 / embodiment.control_dt))
    views = list(embodiment.image_keys)
    for i, ep in enumerate(episodes):
        ep.validate(where=f"episode {i}")
        missing = [v for v in views if v not in ep.images]
        if missing:
            raise DataFormatError(f"episode {i} lacks the camera views {missing} of embodiment {embodiment.name!r}")
    codec = pick_codec(codec)
    tasks = list(dict.fromkeys(ep.instruction for ep in episodes))
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent if out.parent.exists() else None))
    try:
        rows, metas, frames = [], [], {v: [] for v in views}
        index, t_video = 0, 0.0
        for e, ep in enumerate(episodes):
            T = ep.num_steps
            L = T + 1
            action = np.concatenate([ep.actions, ep.actions[-1:]]).astype(np.float32)  # a repeat for the last frame

            def per_step(x, dtype, fill, T=T):
                x = np.zeros(T, dtype) if x is None else np.asarray(x, dtype)
                return np.concatenate([x, np.asarray([fill], dtype)])

            success = per_step(ep.success, bool, bool(ep.success[-1]) if T else False)
            done = per_step(ep.terminated, bool, False)
            trunc = per_step(ep.truncated, bool, False)
            reward = per_step(ep.rewards, np.float32, 0.0)
            task_index = tasks.index(ep.instruction)
            for t in range(L):
                rows.append({"observation.state": ep.state[t].astype(np.float32), "action": action[t],
                             "observation.ee_pose_base": ep.ee_pose_base[t].astype(np.float32),
                             "observation.base_pose": ep.base_pose[t].astype(np.float32),
                             "next.success": bool(success[t]), "next.done": bool(done[t]),
                             "dt_gym.truncated": bool(trunc[t]), "next.reward": float(reward[t]),
                             "timestamp": np.float32(t / fps), "frame_index": t, "episode_index": e,
                             "index": index + t, "task_index": task_index})
            for v in views:
                frames[v].extend(ep.images[v])
            meta = {"episode_index": e, "tasks": [ep.instruction], "length": L, "data/chunk_index": 0,
                    "data/file_index": 0, "dataset_from_index": index, "dataset_to_index": index + L,
                    "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0}
            for v in views:
                key = f"observation.images.{v}"
                meta.update({f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                             f"videos/{key}/from_timestamp": t_video, f"videos/{key}/to_timestamp": t_video + L / fps})
            metas.append(meta)
            index += L
            t_video += L / fps
        vectors = {"observation.state": embodiment.state_dim, "action": embodiment.action_dim,
                   "observation.ee_pose_base": 7, "observation.base_pose": 3}
        schema = pa.schema([*(pa.field(k, pa.list_(pa.float32(), n)) for k, n in vectors.items()),
                            pa.field("next.success", pa.bool_()), pa.field("next.done", pa.bool_()),
                            pa.field("dt_gym.truncated", pa.bool_()), pa.field("next.reward", pa.float32()),
                            pa.field("timestamp", pa.float32()), pa.field("frame_index", pa.int64()),
                            pa.field("episode_index", pa.int64()), pa.field("index", pa.int64()),
                            pa.field("task_index", pa.int64())])
        data_path = tmp / "data" / "chunk-000" / "file-000.parquet"
        data_path.parent.mkdir(parents=True)
        with pq.ParquetWriter(data_path, schema, compression="snappy") as writer:  # one row group per episode
            for m in metas:
                part = rows[m["dataset_from_index"]:m["dataset_to_index"]]
                cols = {f.name: [r[f.name] for r in part] for f in schema}
                writer.write_table(pa.table({k: pa.array(v, type=schema.field(k).type) for k, v in cols.items()}))
        for v in views:
            _encode(frames[v], tmp / "videos" / f"observation.images.{v}" / "chunk-000" / "file-000.mp4", fps,
                    codec, crf)
        ep_path = tmp / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
        ep_path.parent.mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(metas), ep_path)
        tasks_table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()),
                                "__index_level_0__": pa.array(tasks, pa.large_string())})
        pq.write_table(tasks_table, tmp / "meta" / "tasks.parquet")
        h, w = episodes[0].images[views[0]].shape[1:3]
        video_info = {"video.height": h, "video.width": w, "video.codec": "av1" if codec == "libsvtav1" else codec,
                      "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": fps,
                      "video.channels": 3, "has_audio": False}
        features = {
            "observation.state": {"dtype": "float32", "shape": [embodiment.state_dim],
                                  "names": list(embodiment.state_names)},
            "action": {"dtype": "float32", "shape": [embodiment.action_dim], "names": list(embodiment.action_names)},
            "observation.ee_pose_base": {"dtype": "float32", "shape": [7],
                                         "names": ["x", "y", "z", "qw", "qx", "qy", "qz"]},
            "observation.base_pose": {"dtype": "float32", "shape": [3], "names": ["x", "y", "yaw"]},
            **{f"observation.images.{v}": {"dtype": "video", "shape": [h, w, 3],
                                           "names": ["height", "width", "channels"], "info": video_info}
               for v in views},
            "next.success": {"dtype": "bool", "shape": [1], "names": None},
            "next.done": {"dtype": "bool", "shape": [1], "names": None},
            "dt_gym.truncated": {"dtype": "bool", "shape": [1], "names": None},
            "next.reward": {"dtype": "float32", "shape": [1], "names": None},
            **{k: {"dtype": d, "shape": [1], "names": None} for k, d in (
                ("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"), ("index", "int64"),
                ("task_index", "int64"))},
        }
        info = {"codebase_version": "v3.0", "robot_type": embodiment.name, "total_episodes": len(episodes),
                "total_frames": index, "total_tasks": len(tasks), "chunks_size": 1000,
                "data_files_size_in_mb": 100, "video_files_size_in_mb": 200, "fps": fps,
                "splits": {"train": f"0:{len(episodes)}"},
                "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
                "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
                "features": features}
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4))
        stats = {k: _stats(np.stack([r[k] for r in rows])) for k in vectors}
        stats.update({k: _stats(np.asarray([r[k] for r in rows], float)) for k in ("next.reward",)})
        (tmp / "meta" / "stats.json").write_text(json.dumps(stats, indent=1))
        mapping = LeRobotMapping(embodiment=embodiment.to_json(), views={v: f"observation.images.{v}" for v in views},
                                 ee_pose="observation.ee_pose_base", base_pose="observation.base_pose",
                                 task_names={ep.instruction: ep.task for ep in episodes if ep.task})
        (tmp / MAPPING_FILE).write_text(json.dumps(mapping.to_json(), indent=1))
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
