"""Load episode files into train/validation window datasets for either training stage."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from dt_gym.data.episode import DataFormatError, Episode
from dt_gym.data.hdf5 import file_embodiment, open_episodes
from dt_gym.data.windows import WindowDataset, split_episodes
from dt_gym.embodiment import Embodiment

__all__ = ["TrainingData", "load_training_data", "read_episodes", "is_lerobot", "data_embodiment"]


@dataclass
class TrainingData:
    train: WindowDataset
    val: WindowDataset | None
    embodiment: Embodiment
    image_size: int | None
    files: list[str]
    train_episodes: int
    val_episodes: int
    successes: int

    def summary(self) -> dict:
        return {"files": self.files, "embodiment": self.embodiment.name, "image_size": self.image_size,
                "train_episodes": self.train_episodes, "val_episodes": self.val_episodes,
                "successful_episodes": self.successes, "train_windows": len(self.train),
                "val_windows": 0 if self.val is None else len(self.val)}


def is_lerobot(path) -> bool:
    """Whether a ``--data`` entry names a LeRobot v3 dataset (``lerobot:DIR`` or ``lerobot:DIR#MAPPING.json``)."""
    return str(path).startswith("lerobot:")


def data_embodiment(path) -> Embodiment:
    """The embodiment of a ``--data`` entry: an episode file's stored one, or a LeRobot dataset's mapping's."""
    if is_lerobot(path):
        from dt_gym.data.lerobot import MAPPING_FILE, LeRobotMapping, lerobot_info, parse_lerobot_path

        root, mapping = parse_lerobot_path(str(path))
        lerobot_info(root)
        return LeRobotMapping.load(mapping or root / MAPPING_FILE).resolve_embodiment()
    return file_embodiment(path)


def read_episodes(path: str | Path, images: bool = True, views: tuple[str, ...] = ()) -> list[Episode]:
    """Every episode of ``path`` (an episode file, or ``lerobot:DIR[#MAPPING.json]``); an empty file, and with
    ``images`` an episode without camera frames or without one of ``views`` (the embodiment's camera views), is an
    error naming the file and the episodes."""
    if is_lerobot(path):
        from dt_gym.data.lerobot import parse_lerobot_path, read_lerobot

        root, mapping = parse_lerobot_path(str(path))
        episodes = read_lerobot(root, mapping, images=images)
    else:
        episodes = open_episodes(path, images=images)
    if not episodes:
        raise DataFormatError(f"{path}: the file holds no episodes; record some (dt-gym collect) or drop it from "
                              f"--data")
    bare = [i for i, ep in enumerate(episodes) if images and not ep.images]
    if bare:
        raise DataFormatError(f"{path}: episodes {bare[:8]}{' ...' if len(bare) > 8 else ''} have no camera images "
                              f"(no camera views): the file was recorded with obs_mode='state', and training "
                              f"needs images; record it again without \"obs_mode\": \"state\" in --env-kwargs")
    lacking = {i: sorted(set(views) - set(ep.images)) for i, ep in enumerate(episodes) if images}
    lacking = {i: v for i, v in lacking.items() if v}
    if lacking:
        first = next(iter(lacking))
        raise DataFormatError(f"{path}: episodes {list(lacking)[:8]} lack the camera views {lacking[first]} the "
                              f"embodiment needs (episode {first} has {sorted(episodes[first].images)}); record "
                              f"every view of the embodiment's image_keys")
    return episodes


def load_training_data(paths: list[str | Path], horizon: int = 16, val_fraction: float = 0.1, seed: int = 0,
                       images: bool = True, pad_end: bool = False, max_episodes: int | None = None,
                       labels: bool = False) -> TrainingData:
    """Read every episode of ``paths``, split by episode, and build window datasets.

    All files must share one embodiment (checked against each file's stored layout) and one image size.
    ``max_episodes`` keeps the first episodes of the (seeded) training split only: the data-scaling curve uses it.
    ``labels``: windows of relabelled (DAgger) episodes take the expert's chunks (the policy's targets), see
    :class:`~dt_gym.data.windows.WindowDataset`.
    """
    if not paths:
        raise ValueError("load_training_data: no data files given")
    paths = [p if is_lerobot(p) else Path(p) for p in paths]
    embs = {p: data_embodiment(p) for p in paths}
    names = {e.name for e in embs.values()}
    if len(names) != 1:
        raise DataFormatError(f"data files mix embodiments {sorted(names)}: " +
                              ", ".join(f"{getattr(p, 'name', p)}={e.name}" for p, e in embs.items()))
    views = next(iter(embs.values())).image_keys
    episodes = [ep for p in paths for ep in read_episodes(p, images, views)]
    sizes = {img.shape[1:3] for ep in episodes for img in ep.images.values()}
    if len(sizes) > 1:
        raise DataFormatError(f"data files mix image sizes {sorted(sizes)}; record them with one image_size")
    train_eps, val_eps = split_episodes(episodes, val_fraction, seed)
    if max_episodes is not None:
        train_eps = train_eps[:max_episodes]
    train = WindowDataset(train_eps, horizon, pad_end=pad_end, images=images, labels=labels)
    val = WindowDataset(val_eps, horizon, pad_end=pad_end, images=images, labels=labels) if val_eps else None
    size = next(iter(sizes))[0] if sizes else None
    return TrainingData(train, val, next(iter(embs.values())), size, [str(p) for p in paths], len(train_eps),
                        len(val_eps), sum(ep.is_success for ep in episodes))
