"""``dt-gym`` command line: each subcommand lives in the module that implements it.

    dt-gym collect       record expert episodes of a registered env (HDF5 + JSON sidecar)
    dt-gym train-wm      train a trajectory world model (Stage II)
    dt-gym eval-wm       world-model accuracy table (FK, diffusion, transformer, cross-attention, GRU)
    dt-gym train-policy  train the trajectory-guided (or action-only) flow-matching policy (Stage I)
    dt-gym eval-policy   offline policy metrics on held-out demos (action MSE, planned-trajectory ADE)
    dt-gym eval          closed-loop success of policy variants with Wilson intervals
    dt-gym demo          DT with the shipped checkpoints on an ARX LIFT task: table, video, trajectory plot
    dt-gym reproduce     regenerate the shipped checkpoints from scratch
    dt-gym envs          list the registered environment ids
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["main", "build_parser"]

# subcommand -> (module with add_arguments(parser) and run(args), one-line help)
COMMANDS = {
    "collect": ("dt_gym.data.collect_cli", "record expert episodes of a registered env"),
    "train-wm": ("dt_gym.training.train_world_model", "train a trajectory world model (Stage II)"),
    "eval-wm": ("dt_gym.evaluation.world_model_accuracy", "world-model accuracy table on held-out windows"),
    "train-policy": ("dt_gym.training.train_policy", "train the flow-matching policy (Stage I)"),
    "eval-policy": ("dt_gym.evaluation.policy_offline", "offline policy metrics on held-out demonstrations"),
    "eval": ("dt_gym.evaluation.closed_loop", "closed-loop success of policy variants"),
    "demo": ("dt_gym.experiments.demo", "run DT with the shipped checkpoints (table, video, plot)"),
    "reproduce": ("dt_gym.experiments.reproduce", "regenerate the shipped checkpoints from scratch"),
    "envs": ("dt_gym.envs.listing", "list the registered environment ids"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The full parser; only ``command``'s module is imported (each subcommand's module loads on use)."""
    parser = argparse.ArgumentParser(prog="dt-gym", description="DreamTrajectory for Gymnasium")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        if name == command:
            importlib.import_module(module).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    args = build_parser(command if command in COMMANDS else None).parse_args(argv)
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except (ValueError, FileNotFoundError, FileExistsError, KeyError, TypeError) as e:
        # user errors get one clear line, not a traceback; DT_GYM_DEBUG=1 shows the traceback
        import os

        if os.environ.get("DT_GYM_DEBUG"):
            raise
        print(f"dt-gym {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
