"""Validated command-line values and the command line's error type, :class:`UsageError`.

Subcommands parse their flags with these types, so a bad value fails while parsing, before any work starts:
argparse prints ``dt-gym CMD: error: argument --workers: must be an integer >= 1, got 0`` and exits with 2.
Checks that involve several flags (or the file system) raise :class:`UsageError` from ``run``, which ``dt-gym``
prints as one line (exit 2).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

__all__ = ["OneLineParser", "UsageError", "positive_int", "nonnegative_int", "json_object", "output_dir", "device",
           "check_device"]


class UsageError(ValueError):
    """A command-line flag, or a combination of flags, cannot work (names the flag, the value and the fix)."""


def _int(text: str, low: int) -> int:
    try:
        value = int(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {value}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an int >= 1 (counts of episodes, workers, envs, windows, threads)."""
    return _int(text, 1)


def nonnegative_int(text: str) -> int:
    """argparse type: an int >= 0 (seeds, optional counts where 0 means none)."""
    return _int(text, 0)


def json_object(text: str) -> dict:
    """argparse type: a JSON object (``--env-kwargs '{"image_size": 64}'``), returned as a dict."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"is not valid JSON ({e}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object of keyword arguments such as "
                                         f"'{{\"image_size\": 64}}', got a JSON {type(value).__name__}: {text!r}")
    return value


def output_dir(text: str) -> str:
    """argparse type: a directory to write results into (created later); an existing file there, or a directory
    without write permission, is an error now, not after the evaluation ran."""
    path = Path(text)
    while not path.exists() and path != path.parent:
        path = path.parent
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r}: {path} is a file, not a directory")
    if path.exists() and not os.access(path, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"{text!r}: no write permission for {path}")
    return text


def check_device(name) -> object:
    """The ``torch.device`` for ``name``, or a ``ValueError`` saying why this machine cannot use it.

    Checked up front, so a run fails in its first second instead of after loading data (``torch.device("banana")``
    and CUDA on a CPU-only torch otherwise fail deep inside the first ``.to(device)``).
    """
    import torch

    try:
        dev = torch.device(name)
    except (RuntimeError, TypeError, ValueError):
        raise ValueError(f"device {name!r} is not a torch device; use cpu, cuda, cuda:N or mps") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {name!r}: this torch ({torch.__version__}) cannot use CUDA here "
                             f"(torch.cuda.is_available() is False); use cpu or install a CUDA build of torch")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"device {name!r}: only {torch.cuda.device_count()} CUDA device(s) are visible")
    elif dev.type == "mps":
        if not torch.backends.mps.is_available():
            raise ValueError(f"device {name!r}: MPS is not available on this machine; use cpu")
    elif dev.type != "cpu":
        raise ValueError(f"device {name!r}: dt_gym runs on cpu, cuda or mps, not {dev.type}")
    return dev


def device(text: str) -> str:
    """argparse type: a device this machine can use (see :func:`check_device`); returned as given."""
    if text == "cpu":  # the default: no need to import torch just to parse the flags
        return text
    try:
        check_device(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a bad flag is one line: the usage block of a command with 30 flags buries the error."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")
