"""Functions Ray workers run in tests/test_ray_backend.py (importable by name: the workers get tests/ on their
path)."""

import os
from pathlib import Path


def double_or_die_once(marker: str, item: int) -> int:
    """``2 * item``; the first worker to run item 1 kills itself (as an out-of-memory kill or a lost node would)."""
    if item == 1 and not Path(marker).exists():
        Path(marker).write_text("died")
        os._exit(1)
    return 2 * item


def fail_on_two(shared, item: int) -> int:
    if item == 2:
        raise ValueError("item 2 is bad")
    return item
