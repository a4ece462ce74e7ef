"""``dt-gym`` command line: each subcommand lives in the module that implements it.

    dt-gym collect       record expert episodes of a registered env (HDF5 + JSON sidecar)
    dt-gym train-wm      train a trajectory world model (Stage II)
    dt-gym eval-wm       world-model accuracy table (FK, diffusion, transformer, cross-attention, GRU)
    dt-gym train-policy  train the trajectory-guided (or action-only) flow-matching policy (Stage I)
    dt-gym train-verifier  train the same-state candidate verifier on counterfactual labels
    dt-gym eval-policy   offline policy metrics on held-out demos (action MSE, planned-trajectory ADE)
    dt-gym eval          closed-loop success of policy variants with Wilson intervals
    dt-gym demo          DT with the shipped checkpoints on an ARX LIFT task: table, video, trajectory plot
    dt-gym reproduce     regenerate the shipped checkpoints from scratch
    dt-gym envs          list the registered environment ids
    dt-gym export        write episode files as a LeRobot v3 dataset (--to lerobot)
    dt-gym exp NAME      run an experiment (ablation, refiner-sweep, label-candidates, headroom, ...)

A user error (a bad flag, a missing or damaged file, an unknown env id) prints one line,
``dt-gym CMD: error: ...``, and exits with 2; ``dt-gym --debug CMD ...`` (or ``DT_GYM_DEBUG=1``) shows the
traceback instead. Ctrl-C prints one line and exits with 130. The error types are listed in docs/errors.md.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from dt_gym.cli_args import OneLineParser, UsageError
from dt_gym.data.episode import DataFormatError
from dt_gym.embodiment import EmbodimentMismatchError
from dt_gym.envs.errors import EnvError
from dt_gym.safe_io import OutputLockedError, is_disk_full

__all__ = ["main", "build_parser", "handle_errors", "USER_ERRORS"]

# What a user can cause, one type per layer, each naming the file / field / value and the fix: UsageError (flags),
# DataFormatError (episode files), CheckpointError (checkpoint directories; a ValueError, defined in
# dt_gym.checkpoint, which imports torch), EnvError (env ids, kwargs, backends), EmbodimentMismatchError (a model
# or dataset made for another robot); ValueError is the library's bad-input convention, and the OSError subclasses
# are paths. Anything else is a bug and keeps its traceback.
USER_ERRORS = (UsageError, DataFormatError, EnvError, EmbodimentMismatchError, ValueError, FileNotFoundError,
               FileExistsError, IsADirectoryError, NotADirectoryError, PermissionError, OutputLockedError)

# subcommand -> (module with add_arguments(parser) and run(args), one-line help)
COMMANDS = {
    "collect": ("dt_gym.data.collect_cli", "record expert episodes of a registered env"),
    "train-wm": ("dt_gym.training.train_world_model", "train a trajectory world model (Stage II)"),
    "eval-wm": ("dt_gym.evaluation.world_model_accuracy", "world-model accuracy table on held-out windows"),
    "train-policy": ("dt_gym.training.train_policy", "train the flow-matching policy (Stage I)"),
    "train-verifier": ("dt_gym.experiments.train_verifier", "train the same-state candidate verifier on labels"),
    "eval-policy": ("dt_gym.evaluation.policy_offline", "offline policy metrics on held-out demonstrations"),
    "eval": ("dt_gym.evaluation.eval_cli", "closed-loop success of policy variants (local or Ray)"),
    "demo": ("dt_gym.experiments.demo", "run DT with the shipped checkpoints (table, video, plot)"),
    "reproduce": ("dt_gym.experiments.reproduce", "regenerate the shipped checkpoints from scratch"),
    "envs": ("dt_gym.envs.listing", "list the registered environment ids"),
    "export": ("dt_gym.data.export_cli", "write episode files as a LeRobot v3 dataset"),
    "exp": ("dt_gym.experiments.registry", "run an experiment (dt-gym exp --help lists them)"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The full parser; only ``command``'s module is imported (each subcommand's module loads on use)."""
    parser = OneLineParser(prog="dt-gym", description="DreamTrajectory for Gymnasium")
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback of an error instead of one line (also: DT_GYM_DEBUG=1)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        # also after the command (dt-gym train-wm ... --debug); SUPPRESS keeps the main parser's value otherwise
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
        if name == command:
            importlib.import_module(module).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    args = build_parser(command if command in COMMANDS else None).parse_args(argv)
    label = args.command if args.command != "exp" else f"exp {args.name}"
    return handle_errors(label, lambda: int(importlib.import_module(args._module).run(args) or 0), args.debug)


def handle_errors(command: str, call, debug: bool = False) -> int:
    """Run ``call()`` as the ``dt-gym`` command ``command``: a user error prints one line and returns 2, Ctrl-C one
    line and 130, a full disk one line and 2; ``debug`` (or ``DT_GYM_DEBUG=1``) re-raises instead."""
    debug = debug or bool(os.environ.get("DT_GYM_DEBUG"))
    try:
        return call()
    except SystemExit as e:  # argparse inside an experiment has printed its one line already
        if e.code is None or isinstance(e.code, int):
            return e.code or 0
        print(f"dt-gym {command}: error: {e.code}", file=sys.stderr)
        return 2
    except USER_ERRORS as e:
        if debug:
            raise
        print(f"dt-gym {command}: error: {_first_line(e)}", file=sys.stderr)
        return 2
    except OSError as e:
        if debug or not is_disk_full(e):
            raise
        # a full disk / quota / ulimit -f: every writer here is atomic or flushed per item, so what was complete
        # before is intact; a writer that knows more (collect: how many episodes the file holds) says so itself
        says_what_is_kept = hasattr(e, "held")
        message = e.strerror if says_what_is_kept else (f"no space left to write ({_first_line(e)}); free space or "
                                                        f"raise the limit, then rerun (finished work is kept)")
        print(f"dt-gym {command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        if debug:
            raise
        # a command that knows what Ctrl-C left behind says so (collect: how many episodes the file holds)
        print(str(e) or f"dt-gym {command}: interrupted", file=sys.stderr)
        return 130


def _first_line(error: BaseException) -> str:
    """The message's first line; longer messages (an install recipe) are for --debug."""
    lines = str(error).strip().splitlines() or [type(error).__name__]
    more = f" ({len(lines) - 1} more lines: rerun with dt-gym --debug)" if len(lines) > 1 else ""
    return lines[0] + more


if __name__ == "__main__":
    sys.exit(main())
