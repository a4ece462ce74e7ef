"""One resumable store of finished work ("cells") for every experiment: resume, lock, merge.

A cell is one unit of work with a string key (an episode seed, a ``task/config/seed`` evaluation): its record
(JSON) and optional arrays (``.npz``) are written atomically into ``DIR/cells/`` when it finishes, so a killed run
loses only the cells in flight and a rerun skips every finished one. Processes (or Ray workers) sharing a store
coordinate through a per-cell lock: a cell another process is running is skipped, never run twice, and a cell
that finished meanwhile is not redone.

The store remembers the settings it was made with (``DIR/store.json``); opening it with other settings is refused
with one line naming the differing fields, so a resume can never pool cells of two different experiments.
"""

from __future__ import annotations

import contextlib
import json
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from dt_gym.safe_io import OutputLockedError, atomic_path, atomic_write_text, exclusive_lock

__all__ = ["CellStore", "CellBusy", "StoreMismatch", "code_version"]

_KEY = re.compile(r"^[A-Za-z0-9_.=+-]+$")
_CODE: dict = {}  # this process's code_version(), asked once


class CellBusy(RuntimeError):
    """Another process holds this cell's lock (it is running it)."""


class StoreMismatch(ValueError):
    """The store in this directory was made with other settings."""


def _jsonable(x):
    return json.loads(json.dumps(x, default=str))


# Tracked paths whose uncommitted edits do not make a result "+dirty": prose and the test suite compute nothing a
# cell records, and a registered run's cells must stay clean while its report is being written beside it.
NOT_CODE = ("docs", "tests", "README.md")


def code_version(root: str | Path | None = None) -> str:
    """The git commit of the dt_gym checkout running (``+dirty`` with uncommitted changes to anything but
    ``NOT_CODE``), or the package version outside a checkout: each cell records what computed it."""
    import subprocess

    import dt_gym

    root = Path(root) if root is not None else Path(dt_gym.__file__).resolve().parents[1]
    try:
        commit = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                *(f":(exclude){p}" for p in NOT_CODE)], cwd=root,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return commit + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return f"dt_gym {dt_gym.__version__}"


class CellStore:
    """Finished cells of one experiment in ``directory`` (created if needed).

    Args:
        directory: the experiment's output directory; cells live in ``directory/cells``.
        settings: what defines the experiment (task, model, protocol parameters...): JSON-able. A store opened
            again must be opened with equal settings (the fields in ``volatile`` may differ: thread counts,
            progress flags, the number of episodes asked for this time).
    """

    def __init__(self, directory: str | Path, settings: dict, volatile: tuple[str, ...] = ()):
        self.directory = Path(directory)
        self.cells = self.directory / "cells"
        self.cells.mkdir(parents=True, exist_ok=True)
        self.settings = _jsonable(settings)
        meta = self.directory / "store.json"
        if meta.is_file():
            try:
                saved = json.loads(meta.read_text())["settings"]
            except (ValueError, KeyError) as e:
                raise StoreMismatch(f"{meta} is damaged ({e}); move it away to start a new store") from None
            diff = sorted(k for k in set(saved) | set(self.settings)
                          if k not in volatile and saved.get(k) != self.settings.get(k))
            if diff:
                shown = "; ".join(f"{k}: stored {saved.get(k)!r}, now {self.settings.get(k)!r}" for k in diff[:4])
                raise StoreMismatch(f"{self.directory} holds cells of another configuration ({shown}); use another "
                                    f"--out or the same settings")
        else:
            atomic_write_text(meta, json.dumps({"settings": self.settings}, indent=1, sort_keys=True))

    # ------------------------------------------------------------------ reading
    def _path(self, key: str, suffix: str) -> Path:
        if not _KEY.match(key):
            raise ValueError(f"cell key {key!r}: use letters, digits and _.=+- only")
        return self.cells / f"{key}{suffix}"

    def has(self, key: str) -> bool:
        return self._path(key, ".json").is_file()

    def keys(self) -> list[str]:
        return sorted(p.stem for p in self.cells.glob("*.json"))

    def get(self, key: str) -> dict:
        try:
            return json.loads(self._path(key, ".json").read_text())
        except FileNotFoundError:
            raise KeyError(f"no finished cell {key!r} in {self.cells}") from None

    def arrays(self, key: str) -> dict[str, np.ndarray]:
        path = self._path(key, ".npz")
        if not path.is_file():
            return {}
        with np.load(path, allow_pickle=False) as f:  # no pickles: a cell file cannot run code
            return {k: f[k] for k in f.files}

    def records(self) -> list[dict]:
        """Every finished cell's record, in key order."""
        return [self.get(k) for k in self.keys()]

    # ------------------------------------------------------------------ writing
    @contextlib.contextmanager
    def claim(self, key: str) -> Iterator[None]:
        """Hold ``key``'s lock while running it; raises :class:`CellBusy` if another process runs it, and also if
        it finished meanwhile (check :meth:`has` first to tell the two apart)."""
        try:
            with exclusive_lock(self._path(key, ""), what=f"cell {key}"):
                if self.has(key):
                    raise CellBusy(f"cell {key} finished meanwhile")
                yield
        except OutputLockedError as e:
            raise CellBusy(str(e)) from None

    def put(self, key: str, record: dict, arrays: dict[str, np.ndarray] | None = None) -> None:
        """Store a finished cell: the arrays first, then the record (a cell counts as finished once its record
        exists, so a kill between the two leaves it unfinished, never half-finished)."""
        if arrays:
            with atomic_path(self._path(key, ".npz")) as tmp:
                with open(tmp, "wb") as f:
                    np.savez_compressed(f, **arrays)
        record = {**record, "code": record.get("code") or _CODE.setdefault("v", code_version())}
        atomic_write_text(self._path(key, ".json"), json.dumps(_jsonable(record), indent=1))

    def run(self, key: str, work) -> dict | None:
        """Run ``work() -> (record, arrays | None)`` for ``key`` unless it is finished or running elsewhere;
        returns the record (the stored one if finished), or ``None`` if another process is running it."""
        if self.has(key):
            return self.get(key)
        try:
            with self.claim(key):
                record, arrays = work()
                self.put(key, record, arrays)
                return self.get(key)
        except CellBusy:
            return self.get(key) if self.has(key) else None

    def run_or_wait(self, key: str, work, poll_s: float = 5.0) -> dict:
        """:meth:`run`, but a cell another process is running is waited for (and computed here if that process
        died without finishing it): the record, never ``None``. Processes of one command then share its cells
        where a later step needs the result instead of skipping it."""
        import time

        said = False
        while (record := self.run(key, work)) is None:
            if not said:
                print(f"waiting for cell {key!r}: another process on this run directory is computing it", flush=True)
                said = True
            time.sleep(poll_s)
        return record
