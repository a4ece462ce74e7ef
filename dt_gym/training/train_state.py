"""``train_state.pt``: what a training run needs to continue (weights, EMA, optimizer, schedule position, RNG),
written so that a kill or a full disk never leaves it half-written, and read so that it can never run code.

* :func:`save_train_state` writes atomically (:mod:`dt_gym.safe_io`) and keeps the state it replaces as
  ``train_state.prev.pt`` (a hard link: no copy);
* :func:`load_train_state` reads with ``torch.load(weights_only=True)``: tensors, numbers, strings, lists and dicts
  only, so a crafted file cannot execute anything; a damaged or refused file is reported in one line and the
  previous state is used.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import torch

from dt_gym.safe_io import atomic_path

__all__ = ["TrainStateError", "save_train_state", "load_train_state", "previous_state"]

_REQUIRED = ("model", "ema", "opt", "step", "best", "bad_vals", "history", "torch_rng")


class TrainStateError(ValueError):
    """No readable ``train_state.pt`` to resume from (damaged, or holding more than tensors and plain data)."""


def previous_state(path: Path) -> Path:
    """``train_state.prev.pt`` beside ``train_state.pt``: the state one validation older."""
    return path.with_name(path.stem + ".prev" + path.suffix)


def save_train_state(path: str | Path, state: dict) -> None:
    """Write ``train_state.pt`` atomically, keeping the one it replaces as ``train_state.prev.pt``.

    The new state goes to a temporary file (fsynced, then renamed), so a kill or a full disk mid-save leaves the
    previous state whole; the previous state is hard-linked to ``.prev`` first, the last good one
    :func:`load_train_state` falls back to if the current file is ever found damaged."""
    path = Path(path)
    prev = previous_state(path)
    with atomic_path(path) as tmp:
        torch.save(state, tmp)
        if path.is_file():
            with atomic_path(prev) as link_tmp:  # a second name for the old state, replaced atomically too
                link_tmp.unlink()
                try:
                    os.link(path, link_tmp)
                except OSError:  # a filesystem without hard links: copy
                    import shutil

                    shutil.copyfile(path, link_tmp)


def _load_state_file(path: Path) -> dict:
    # weights_only: a train_state.pt holds tensors, numbers, strings, lists and dicts; a pickle that would build
    # any other object (run code) is refused
    st = torch.load(path, weights_only=True, map_location="cpu")
    missing = [k for k in _REQUIRED if not isinstance(st, dict) or k not in st]
    if missing:
        raise ValueError(f"it lacks the entries {missing}")
    return st


def load_train_state(path: str | Path) -> dict:
    """The training state saved by :func:`save_train_state`, read with ``torch.load(weights_only=True)``.

    A damaged or unsafe ``train_state.pt`` is reported in one line on stderr and the previous state
    (``train_state.prev.pt``, one validation older) is used; with neither readable, :class:`TrainStateError`
    names both files."""
    path = Path(path)
    problems = []
    for candidate in (path, previous_state(path)):
        if not candidate.is_file():
            problems.append(f"{candidate} does not exist")
            continue
        try:
            st = _load_state_file(candidate)
        except Exception as e:  # noqa: BLE001  (a damaged pickle raises many types; each is reported)
            reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            if "weights_only" in str(e) or "Unsupported global" in str(e):
                reason = "it holds objects other than tensors and plain data (refused: loading it could run code)"
            problems.append(f"{candidate} cannot be read: {reason[:200]}")
            print(f"train: {problems[-1]}", file=sys.stderr)
            continue
        if candidate != path:
            print(f"train: resuming from the previous state {candidate} (step {st['step']})", file=sys.stderr)
        return st
    raise TrainStateError(f"--resume: no readable training state ({'; '.join(problems)}); rerun with --overwrite "
                          f"to start over")
