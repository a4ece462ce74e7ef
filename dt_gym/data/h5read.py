"""The one guarded path for reading HDF5 episode files: every failure is a :class:`DataFormatError` naming the file,
the group and the dataset or attribute.

h5py reports a damaged file as a bare ``OSError`` (``Can't synchronously read data (filter returned failure during
read)`` for a corrupted gzip chunk, ``truncated file: eof = ...`` on open) or ``RuntimeError`` (a corrupted
symbol table), naming neither file nor field. Both readers (:mod:`dt_gym.data.hdf5` for dt_gym files,
:mod:`dt_gym.data.mshab_format` for MS-HAB's layout) use only these functions to touch a file.
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import h5py
import numpy as np

from dt_gym.data.episode import DataFormatError

__all__ = ["member_names", "open_h5", "guard", "has", "group",
           "read_array", "read_attr", "read_json_attr", "episode_keys", "DAMAGED_HINT"]

DAMAGED_HINT = "the file is damaged (truncated or corrupted on disk): record it again or restore a copy"
_H5_ERRORS = (OSError, RuntimeError, KeyError, ValueError)  # what h5py raises for damaged files and objects
_MISSING = object()


def open_h5(path: str | Path) -> h5py.File:
    """Open ``path`` read-only; a missing file is ``FileNotFoundError``, anything h5py cannot open a
    :class:`DataFormatError`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"episode file not found: {path}")
    if path.stat().st_size == 0:
        raise DataFormatError(f"{path}: the file is empty (0 bytes): a collection that died before writing "
                              f"anything? record it again")
    try:
        return h5py.File(path, "r")
    except _H5_ERRORS as e:
        raise DataFormatError(f"{path}: not a readable HDF5 file ({e}); {DAMAGED_HINT}") from None


@contextlib.contextmanager
def guard(path: Path, what: str):
    """Turn any h5py failure inside the block into a :class:`DataFormatError` about ``what`` in ``path``."""
    try:
        yield
    except DataFormatError:
        raise
    except _H5_ERRORS as e:
        raise DataFormatError(f"{path}: cannot read {what} ({type(e).__name__}: {e}); {DAMAGED_HINT}") from None


def has(node: h5py.Group, name: str, path: Path) -> bool:
    """Whether ``node`` has a member ``name`` (a damaged link table is an error, not ``False``)."""
    with guard(path, f"{node.name.strip('/') or '/'} (looking up {name!r})"):
        return name in node


def group(node: h5py.Group, name: str, path: Path) -> h5py.Group:
    """The group ``node[name]``; missing or not a group is a :class:`DataFormatError`."""
    where = f"{node.name.rstrip('/')}/{name}".strip("/")
    if not has(node, name, path):
        raise DataFormatError(f"{path}: group {where} is missing")
    with guard(path, f"group {where}"):
        g = node[name]
    if not isinstance(g, h5py.Group):
        raise DataFormatError(f"{path}: {where} is a {type(g).__name__}, expected a group")
    return g


def read_array(node: h5py.Group, name: str, path: Path) -> np.ndarray:
    """The whole dataset ``node[name]`` as numpy; missing or unreadable is a :class:`DataFormatError` naming it."""
    where = f"{node.name.rstrip('/')}/{name}".strip("/")
    if not has(node, name, path):
        raise DataFormatError(f"{path}: dataset {where} is missing")
    with guard(path, f"dataset {where}"):
        ds = node[name]
        if not isinstance(ds, h5py.Dataset):
            raise DataFormatError(f"{path}: {where} is a {type(ds).__name__}, expected a dataset")
        return np.asarray(ds[()])


def read_attr(node, name: str, path: Path, default=_MISSING):
    """Attribute ``name`` of ``node`` (``default`` when absent; without a default, absent is an error)."""
    where = node.name.strip("/") or "the file"
    with guard(path, f"attribute {name!r} of {where}"):
        present = name in node.attrs
        value = node.attrs[name] if present else None
    if not present:
        if default is _MISSING:
            raise DataFormatError(f"{path}: {where} has no attribute {name!r}")
        return default
    return value.decode() if isinstance(value, bytes) else value


def read_json_attr(node, name: str, path: Path, default=_MISSING):
    """A JSON-encoded attribute, parsed (``default``, already parsed, when absent); broken JSON is a
    :class:`DataFormatError` naming the file and the attribute."""
    text = read_attr(node, name, path, _MISSING if default is _MISSING else None)
    if text is None:
        return default
    try:
        return json.loads(text)
    except (TypeError, ValueError) as e:
        where = node.name.strip("/") or "the file"
        raise DataFormatError(f"{path}: attribute {name!r} of {where} is not valid JSON ({e}): "
                              f"{str(text)[:80]!r}") from None


def member_names(node: h5py.Group, path: Path) -> list[str]:
    """The member names of a group, sorted (a damaged link table is a :class:`DataFormatError`)."""
    with guard(path, f"the members of {node.name.strip('/') or '/'}"):
        return sorted(node)


def episode_keys(f: h5py.File, path: Path) -> list[str]:
    """The ``traj_<i>`` group names in episode order; other names are ignored, ``traj_x`` is an error."""
    with guard(path, "the list of episode groups"):
        keys = [k for k in f if k.startswith("traj_")]
    try:
        return sorted(keys, key=lambda k: int(k[5:]))
    except ValueError:
        raise DataFormatError(f"{path}: episode groups must be named traj_<int>, got {sorted(keys)}") from None
