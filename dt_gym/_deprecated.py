"""Old import paths that still work for one release, with a ``DeprecationWarning`` naming the new one."""

from __future__ import annotations

import warnings

__all__ = ["warn_moved"]


def warn_moved(old: str, new: str) -> None:
    """Warn (once per import of ``old``) that module ``old`` moved to ``new``."""
    warnings.warn(f"{old} moved to {new}; the old import path will be removed in the next release",
                  DeprecationWarning, stacklevel=3)
