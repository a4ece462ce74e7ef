"""``dt-gym collect --env ID --episodes N --out FILE.h5 [--noise none|low|medium|high | --policy DIR]``."""

from __future__ import annotations

import argparse
from pathlib import Path

from dt_gym.backends import BACKENDS, make_backend
from dt_gym.cli_args import json_object, nonnegative_int, positive_int
from dt_gym.data.collect import PolicySource, collect_episodes
from dt_gym.data.hdf5 import check_output_file
from dt_gym.experts import ExpertNoise

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--env", required=True, help="registered env id, e.g. dt_gym/ArxLift-PickPlace-v0")
    p.add_argument("--episodes", type=positive_int, required=True, help="number of episodes")
    p.add_argument("--out", required=True, help="output .h5 file (a .json sidecar is written next to it), or with "
                   "--format lerobot the dataset directory")
    p.add_argument("--format", default="dt_gym", choices=["dt_gym", "lerobot"],
                   help="dt_gym: an HDF5 episode file; lerobot: a LeRobot v3 dataset directory (recorded into a "
                        "temporary episode file first, exported when every episode is in)")
    p.add_argument("--noise", default="none", choices=["none", "low", "medium", "high", "actuation"],
                   help="expert noise preset (noisy experts also fail: Stage II data)")
    p.add_argument("--policy", default=None, help="record rollouts of this policy checkpoint instead of the expert")
    p.add_argument("--selection", default="random", choices=["random", "original"],
                   help="with --policy: perturb each chunk like a refinement candidate (random) or not")
    p.add_argument("--sigma", type=float, default=0.05, help="with --policy: perturbation scale")
    p.add_argument("--seed", type=nonnegative_int, default=0,
                   help="seed of the first episode (episode i uses seed + i)")
    p.add_argument("--workers", type=positive_int, default=1, help="parallel worker processes")
    p.add_argument("--backend", choices=BACKENDS, default="local",
                   help="local (this machine, --workers processes) or ray (one episode per Ray task; the file is "
                        "the one a local run writes)")
    p.add_argument("--address", default=None, help="Ray cluster address (--backend ray; default: a local instance)")
    p.add_argument("--env-kwargs", type=json_object, default="{}",
                   help='JSON kwargs for gym.make, e.g. \'{"image_size": 64}\'')
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.add_argument("--past-success", action="store_true",
                   help="expert only: keep recording after success until the expert's script ends (demos for the "
                        "policy: the last windows before success get real futures instead of padding)")


def run(args: argparse.Namespace) -> int:
    import dt_gym  # noqa: F401  (registers the env ids)

    source = PolicySource(args.policy, args.selection, sigma=args.sigma) if args.policy else None
    noise = None if source is not None else ExpertNoise.preset(args.noise)
    target = Path(args.out)
    if args.format == "lerobot":
        if target.exists() and not args.overwrite:
            raise FileExistsError(f"{target} exists; pass --overwrite to replace it, or choose another directory")
        episodes_file = target.with_name(f".{target.name}.episodes.h5")  # removed once exported
        check_output_file(episodes_file, overwrite=True)
    else:
        episodes_file = target
        check_output_file(target, args.overwrite)  # before a Ray instance is started for nothing
    backend = make_backend(args.backend, args.address)
    try:
        summary = collect_episodes(args.env, args.episodes, episodes_file, noise, seed=args.seed,
                                   env_kwargs=args.env_kwargs, workers=args.workers,
                                   overwrite=args.overwrite or args.format == "lerobot", policy=source,
                                   past_success=args.past_success, backend=backend)
    finally:
        backend.close()
    if args.format == "lerobot":
        from dt_gym.data.hdf5 import file_embodiment, open_episodes, sidecar_path
        from dt_gym.data.lerobot_writer import write_lerobot

        write_lerobot(open_episodes(episodes_file), target, file_embodiment(episodes_file), overwrite=args.overwrite)
        lock = episodes_file.with_name(f".{episodes_file.name}.lock")
        for done in (episodes_file, sidecar_path(episodes_file), lock):
            done.unlink(missing_ok=True)
        summary.path = target
    print(f"wrote {summary.episodes} episodes ({summary.steps} steps, {summary.successes} successes, "
          f"{100 * summary.success_rate:.1f}%) to {summary.path}")
    return 0
