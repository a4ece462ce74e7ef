"""Construction-time checks shared by the ``@dataclass`` configs: every number real and finite, in its range.

A NaN compares false with everything, so a check written ``if x < 0: raise`` lets it through, and a NaN weight then
makes every score NaN at run time (``eval`` exited 0 with candidate 0 chosen every time). :func:`check_numbers`
runs over every field annotated ``float`` / ``int`` (``| None`` allowed where the default is ``None``) before the
config's own range checks, and :func:`check_range` states a range once, NaN-safe.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from pathlib import Path

import numpy as np

__all__ = ["check_numbers", "check_range", "check_embodiment_fields"]

_FLOAT = {"float", "float | None"}
_INT = {"int", "int | None"}


def _kind(annotation) -> str | None:
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
    if text in _FLOAT:
        return "float"
    if text in _INT:
        return "int"
    return None


def check_numbers(config) -> None:
    """Raise ``ValueError`` naming ``Class.field`` for any ``float`` field that is not a finite real number (ints
    are fine) and any ``int`` field that is not an int (bools are refused for both). ``None`` passes where the
    annotation allows it."""
    cls = type(config).__name__
    for f in dataclasses.fields(config):
        kind = _kind(f.type)
        if kind is None:
            continue
        v = getattr(config, f.name)
        if v is None and "None" in str(f.type):
            continue
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            raise ValueError(f"{cls}.{f.name} must be a{'n integer' if kind == 'int' else ' number'}, got {v!r}")
        if kind == "int" and int(v) != v:
            raise ValueError(f"{cls}.{f.name} must be an integer, got {v!r}")
        if not math.isfinite(float(v)):
            raise ValueError(f"{cls}.{f.name} must be finite, got {v!r}")


def check_range(config, name: str, low: float | None = None, high: float | None = None,
                low_open: bool = False, high_open: bool = False) -> None:
    """``low <= value <= high`` (``<`` where ``*_open``), else ``ValueError`` naming ``Class.name`` and the range;
    NaN always fails."""
    v = getattr(config, name)
    ok = isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(float(v))
    if ok and low is not None:
        ok = v > low if low_open else v >= low
    if ok and high is not None:
        ok = v < high if high_open else v <= high
    if not ok:
        lo = "" if low is None else f"{low} {'<' if low_open else '<='} "
        hi = "" if high is None else f" {'<' if high_open else '<='} {high}"
        raise ValueError(f"{type(config).__name__}.{name} must be {lo}{name}{hi}, got {v!r}")


def check_embodiment_fields(self, where: str) -> None:
    """Every entry of an :class:`~dt_gym.embodiment.Embodiment` of the right kind before any layout check: names
    are strings, scales finite numbers, indices ints (a bool is not an index), the URDF path a string that stays
    inside its package."""
    def is_int(x):
        return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))

    def is_real(x):
        return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))

    for name in ("action_names", "state_names", "image_keys"):
        bad = [x for x in getattr(self, name) if not isinstance(x, str) or not x]
        if bad:
            raise ValueError(f"{where}: {name} must be non-empty strings, got {bad[:3]}")
    for name in ("action_scale", "action_offset"):
        bad = [x for x in getattr(self, name) if not is_real(x) or not np.isfinite(float(x))]
        if bad:
            raise ValueError(f"{where}: {name} must be finite numbers, got {bad[:3]}")
    for name in ("base_action", "ee_state", "ee_delta_action", "gripper_action"):
        bad = [x for x in getattr(self, name) if not is_int(x)]
        if bad:
            raise ValueError(f"{where}: {name} must be integer indices, got {bad[:3]}")
    for name in ("joint_delta_action", "joint_target_action", "joint_state"):
        bad = [x for x in getattr(self, name) if not (isinstance(x, tuple) and len(x) == 2 and isinstance(x[0], str)
                                                      and is_int(x[1]))]
        if bad:
            raise ValueError(f"{where}: {name} must be (joint name, integer index) pairs, got {bad[:3]}")
    bad = [x for x in self.fixed_joints if not (isinstance(x, tuple) and len(x) == 2 and isinstance(x[0], str)
                                                and is_real(x[1]) and np.isfinite(float(x[1])))]
    if bad:
        raise ValueError(f"{where}: fixed_joints must be (joint name, finite value) pairs, got {bad[:3]}")
    if not is_real(self.control_dt) or not np.isfinite(float(self.control_dt)) or not self.control_dt > 0:
        raise ValueError(f"{where}: control_dt must be a finite number > 0, got {self.control_dt!r}")
    if not is_int(self.base_substeps) or self.base_substeps < 1:
        raise ValueError(f"{where}: base_substeps must be an integer >= 1, got {self.base_substeps!r}")
    for name in ("urdf", "ee_frame", "base_frame", "base_model", "ee_delta_frame"):
        if not isinstance(getattr(self, name), str) or not getattr(self, name):
            raise ValueError(f"{where}: {name} must be a non-empty string, got {getattr(self, name)!r}")
    if self.urdf.startswith("pkg:"):
        package, _, rel = self.urdf[4:].partition("/")
        parts = Path(rel).parts
        if (not package or not all(p.isidentifier() for p in package.split(".")) or not rel
                or Path(rel).is_absolute() or ".." in parts):
            raise ValueError(f"{where}: urdf {self.urdf!r} must be 'pkg:<package>/<path inside it>' (a dotted "
                             f"package name, a relative path without '..'), or a plain file path")
