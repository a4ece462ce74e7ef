"""``dt-gym envs``: the registered ids and what each needs."""

from __future__ import annotations

import argparse

from dt_gym.envs import MANISKILL_ENV_IDS, PYBULLET_ENV_IDS

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", choices=["all", "pybullet", "maniskill"], default="all")


def run(args: argparse.Namespace) -> int:
    if args.backend in ("all", "pybullet"):
        for i in PYBULLET_ENV_IDS:
            print(f"{i}\tPyBullet (core install)")
    if args.backend in ("all", "maniskill"):
        for i in MANISKILL_ENV_IDS:
            need = "mani-skill + mshab + MS-HAB data" if "MSHAB" in i else "mani-skill + Vulkan"
            print(f"{i}\t{need}")
    return 0
