"""Child processes that never outlive the process that started them.

``reproduce --jobs 2`` trains two policies in ``dt-gym train-policy`` subprocesses. Killed with SIGKILL, the
parent cannot clean up, and its children used to go on training for hours. :func:`spawn_tied` starts a child in
the parent's process group (a Ctrl-C or a kill of the group reaches it) and asks the Linux kernel to send it
SIGTERM the moment its parent dies (``prctl(PR_SET_PDEATHSIG)``); :func:`stop_children` ends them when the
parent stops on an error or Ctrl-C. Standard library only.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys

__all__ = ["spawn_tied", "stop_children"]

_PR_SET_PDEATHSIG = 1


def _die_with(parent: int):
    def preexec() -> None:
        if sys.platform.startswith("linux"):
            with contextlib.suppress(OSError, AttributeError):
                libc = ctypes.CDLL(None, use_errno=True)
                libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent:  # the parent died before prctl took effect
            os._exit(1)

    return preexec


def spawn_tied(cmd: list[str], **popen_kwargs) -> subprocess.Popen:
    """``subprocess.Popen(cmd)`` in this process's group, terminated by the kernel if this process dies."""
    if popen_kwargs.get("start_new_session"):
        raise ValueError("spawn_tied: a tied child stays in its parent's session (start_new_session=False)")
    return subprocess.Popen(cmd, preexec_fn=_die_with(os.getpid()), **popen_kwargs)


def stop_children(procs: list[subprocess.Popen], timeout: float = 10.0) -> None:
    """Terminate the children still running (then kill those that do not stop within ``timeout``)."""
    running = [p for p in procs if p.poll() is None]
    for p in running:
        with contextlib.suppress(ProcessLookupError):
            p.terminate()
    for p in running:
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
