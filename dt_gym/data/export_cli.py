"""``dt-gym export --to lerobot DIR FILE.h5 ...``: dt_gym episode files as a LeRobot v3 dataset.

    dt-gym export --to lerobot runs/lerobot/open_drawer runs/reproduce/data/demos_open_drawer.h5

Every file must hold episodes of one embodiment; the dataset gets their camera views as videos and dt_gym's
labels (EE pose in the base frame, base pose, success, termination, reward) as extra features, and a
``dt_gym_mapping.json`` so ``--data lerobot:DIR`` reads it back. Nothing is written unless every input reads.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dt_gym.cli_args import UsageError, positive_int

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--to", choices=["lerobot"], required=True, help="target format (LeRobot v3.0)")
    p.add_argument("out", help="dataset directory to write (new, or an existing one with --overwrite)")
    p.add_argument("files", nargs="+", help="dt_gym episode files (.h5) of one embodiment")
    p.add_argument("--fps", type=positive_int, default=None, help="frames per second (default: 1 / control_dt)")
    p.add_argument("--codec", default="auto", choices=["auto", "libsvtav1", "h264"],
                   help="video codec (auto: AV1 where this PyAV build encodes it, else H.264)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset directory")


def run(args: argparse.Namespace) -> int:
    from dt_gym.data.episode import DataFormatError
    from dt_gym.data.hdf5 import file_embodiment, open_episodes
    from dt_gym.data.lerobot_writer import write_lerobot

    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise FileExistsError(f"{out} exists; pass --overwrite to replace it, or choose another directory")
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out} is a file; a LeRobot dataset is a directory")
    embs = {f: file_embodiment(f) for f in args.files}
    if len({e.name for e in embs.values()}) != 1:
        raise DataFormatError(f"the files hold episodes of different embodiments: "
                              f"{ {Path(f).name: e.name for f, e in embs.items()} }")
    episodes = [ep for f in args.files for ep in open_episodes(f)]
    path = write_lerobot(episodes, out, next(iter(embs.values())), args.fps, args.codec, overwrite=args.overwrite)
    print(f"wrote {len(episodes)} episodes ({sum(ep.num_steps + 1 for ep in episodes)} frames) to {path}")
    return 0
