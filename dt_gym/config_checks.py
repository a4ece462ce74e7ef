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

__all__ = ["check_numbers", "check_range"]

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
