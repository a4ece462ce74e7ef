"""What every experiment shares: its flags from an ``Args`` dataclass, its resumable cells, its written outputs.

An experiment declares its settings once, as a plain ``@dataclass`` subclassing :class:`ExperimentArgs` (one
field per flag, the trailing ``# comment`` its help, checks in ``__post_init__``); :func:`parse_experiment_args`
turns it into ``--flags`` through :mod:`dt_gym.config_cli`, so a default has one source and a bad value is one
line naming the flag. Work is kept in the one :class:`~dt_gym.experiments.cell_store.CellStore` of the output
directory (resume, lock, merge), and :meth:`ExperimentOutput.write` writes the experiment's JSON, markdown and
figure atomically, so a killed run never leaves a half-written table.

Usage (an experiment module)::

    @dataclass
    class Args(ExperimentArgs):
        out: str = "runs/my_study"  # output directory
        variants: tuple[str, ...] = ("traj", "dt")  # policy variants to compare

    def main(argv=None):
        args = parse_experiment_args(Args, argv, prog="dt-gym exp my-study", description=__doc__)
        output = ExperimentOutput(args.out, "my_study")
        store = output.store({"variants": args.variants, "seed": args.seed}, volatile=("episodes",))
        for v in args.variants:
            store.run(f"{v}_{args.seed}", lambda: (evaluate(v), None))
        output.write({"cells": store.records()}, markdown=table(store.records()))
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from dt_gym.cli_args import OneLineParser, output_dir
from dt_gym.config_checks import check_numbers
from dt_gym.config_cli import add_config_arguments, config_from_args
from dt_gym.experiments.cell_store import CellStore
from dt_gym.safe_io import atomic_path, atomic_write_text

__all__ = ["ExperimentArgs", "experiment_parser", "args_from_namespace", "parse_experiment_args", "apply_threads",
           "ExperimentOutput"]


@dataclass
class ExperimentArgs:
    """The flags every experiment has (subclass it and redeclare a field to change its default). A list flag
    whose default is non-empty (tasks, configs, decisions...) must stay non-empty; one whose default is ``()``
    means "all" or "none" when empty."""

    out: str = "runs/experiment"  # output directory: cells/, NAME.json, NAME.md and the figure
    episodes: int = 10  # episodes (seeds) per cell
    seed: int = 300_000  # first seed (validation 300000+; held-out seeds only in a pre-registered run)
    threads: int = 0  # torch CPU threads (0: torch's default; 1 when another job shares the cores)

    def __post_init__(self):
        check_numbers(self)
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0, got {self.threads}")
        if not str(self.out).strip():
            raise ValueError("out must name a directory")
        for f in dataclasses.fields(self):
            if isinstance(f.default, tuple) and f.default and not getattr(self, f.name):
                raise ValueError(f"{f.name} must not be empty (default: {' '.join(map(str, f.default))})")
        try:  # a file there or a read-only directory is refused now, not after the experiment ran
            output_dir(str(self.out))
        except argparse.ArgumentTypeError as e:
            raise ValueError(f"out {e}") from None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def experiment_parser(cls: type, prog: str, description: str | None = None, epilog: str | None = None):
    """An argument parser with one flag per field of the ``ExperimentArgs`` subclass ``cls`` (type from the
    annotation, help from the field's comment, default the dataclass's); add other flags to it before parsing."""
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls) and issubclass(cls, ExperimentArgs)):
        raise TypeError(f"experiment_parser: {cls!r} is not an ExperimentArgs dataclass")
    parser = OneLineParser(prog=prog, description=description, epilog=epilog,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    add_config_arguments(parser, cls, title="flags (defaults: the experiment's Args)")
    return parser


def args_from_namespace(parser, namespace, cls: type):
    """``cls`` from the parsed flags; a value its checks refuse is one usage line naming it (exit 2). Applies
    ``--threads``."""
    try:
        args = config_from_args(namespace, cls)
    except (TypeError, ValueError) as e:
        parser.error(str(e))
    apply_threads(args.threads)
    return args


def parse_experiment_args(cls: type, argv: list[str] | None, prog: str, description: str | None = None,
                          epilog: str | None = None):
    """Parse ``argv`` into an instance of the ``ExperimentArgs`` subclass ``cls`` (see :func:`experiment_parser`)."""
    parser = experiment_parser(cls, prog, description, epilog)
    return args_from_namespace(parser, parser.parse_args(argv), cls)


def apply_threads(threads: int | None) -> None:
    """``torch.set_num_threads(threads)`` when given (> 0): two jobs on two cores want one thread each, since
    oversubscribed cores are much slower than either job alone."""
    if threads:
        import torch

        torch.set_num_threads(int(threads))


class ExperimentOutput:
    """An experiment's output directory ``out``: its cell store and its ``NAME.json`` / ``NAME.md`` / figure."""

    def __init__(self, out: str | Path, name: str):
        self.out = Path(out)
        self.name = name
        self.out.mkdir(parents=True, exist_ok=True)

    def store(self, settings: dict, volatile: tuple[str, ...] = ()) -> CellStore:
        """The directory's :class:`CellStore` (refused if it holds cells of other ``settings``)."""
        return CellStore(self.out, settings, volatile)

    def path(self, suffix: str) -> Path:
        return self.out / f"{self.name}{suffix}"

    def write(self, data: dict | None = None, markdown: str | None = None,
              figure: Callable[[Path], None] | None = None) -> list[Path]:
        """Write ``NAME.json`` (``data``), ``NAME.md`` (``markdown``) and ``NAME.png`` (``figure(path)`` draws it)
        atomically; returns the paths written."""
        written = []
        if data is not None:
            atomic_write_text(self.path(".json"), json.dumps(data, indent=1, default=str))
            written.append(self.path(".json"))
        if markdown is not None:
            atomic_write_text(self.path(".md"), markdown.rstrip("\n") + "\n")
            written.append(self.path(".md"))
        if figure is not None:
            # the drawing goes to a temporary file with the .png suffix (matplotlib picks the format from it)
            tmp = self.out / f".{self.name}.{os.getpid()}.tmp.png"
            try:
                figure(tmp)
                with atomic_path(self.path(".png")) as final:
                    os.replace(tmp, final)
            finally:
                tmp.unlink(missing_ok=True)
            written.append(self.path(".png"))
        return written
