"""Writing files so that a kill, a full disk or a second writer loses nothing.

* :func:`atomic_path` / :func:`atomic_write_text` / :func:`atomic_write_bytes`: the new content goes to a temporary
  file in the same directory, is fsynced, and replaces the target with one ``os.replace`` (then the directory is
  fsynced). Until that rename the previous file is untouched; after it the new one is complete. A failed write
  (``ENOSPC``, ``EFBIG`` under ``ulimit -f``, an exception, Ctrl-C) removes the temporary file and keeps the old.
* :func:`exclusive_lock`: an advisory ``flock`` on ``.<target>.lock`` held for the life of a writer, so a second
  process that would write the same output is refused in one line (:class:`OutputLockedError`) instead of both
  corrupting it.
* :func:`is_disk_full`: whether an ``OSError`` means "no room" (the CLI reports it in one line).

Standard library only: this module sits at the bottom of the package and every layer may use it.
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "atomic_write_text", "atomic_write_bytes", "fsync_dir", "exclusive_lock",
           "OutputLockedError", "is_disk_full", "DISK_FULL_ERRNOS"]

# "no room": a full disk, a quota, and a file-size limit (ulimit -f, under which Python ignores SIGXFSZ)
DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


class OutputLockedError(RuntimeError):
    """Another process is writing the same output (it holds the lock file)."""


def is_disk_full(error: BaseException) -> bool:
    """Whether ``error`` (or what it was raised from) is an ``OSError`` meaning the disk or a size limit is full."""
    seen = 0
    while error is not None and seen < 8:
        if isinstance(error, OSError) and error.errno in DISK_FULL_ERRNOS:
            return True
        text = str(error).lower()
        if "no space left" in text or "file too large" in text or "disk quota" in text:
            return True
        error, seen = error.__cause__ or error.__context__, seen + 1
    return False


def fsync_dir(directory: str | Path) -> None:
    """fsync a directory so a rename inside it survives a power cut (a no-op where directories cannot be opened)."""
    try:
        fd = os.open(str(directory), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    fd = os.open(str(path), os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` for a writer that takes a file name (``torch.save``, safetensors,
    h5py); on a clean exit it is fsynced and renamed onto ``path``, on any error it is removed and ``path`` is left
    as it was."""
    path = Path(path)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=str(path.parent))
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        _fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_dir(path.parent)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Replace ``path`` with ``data`` atomically (see the module docstring); returns ``path``."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
        f.flush()
    return path


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Replace ``path`` with ``text`` atomically; returns ``path``."""
    return atomic_write_bytes(path, text.encode(encoding))


@contextlib.contextmanager
def exclusive_lock(target: str | Path, what: str = "output") -> Iterator[Path]:
    """Hold an exclusive advisory lock on ``.<target name>.lock`` (beside ``target``) while the block runs.

    Raises :class:`OutputLockedError` at once, naming the target and the holder's pid, if another process holds
    it: two writers of one output would corrupt it. The lock dies with its process (a kill leaves no stale lock;
    the ``.lock`` file itself is harmless and reused).
    """
    import fcntl

    target = Path(target)
    lock_path = target.with_name(f".{target.name}.lock")  # hidden: it outlives the writer (harmless, reused)
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    f = open(lock_path, "a+")
    try:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            raise OutputLockedError(f"{what} {target} is being written by {holder} (it holds {lock_path}); wait for "
                                    f"it to finish or choose another path") from None
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()}")
        f.flush()
        yield lock_path
    finally:
        f.close()  # releases the lock
