"""Children started by dt_gym (reproduce --jobs) die with their parent, even when it is SIGKILLed."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from dt_gym.child_process import spawn_tied, stop_children

ROOT = Path(__file__).resolve().parents[1]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped by init) counts as gone
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split(")")[-1].split()[0] != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux-only")
def test_tied_children_die_when_their_parent_is_killed():
    parent = subprocess.Popen([sys.executable, "-c", textwrap.dedent("""
        import sys, time
        from dt_gym.child_process import spawn_tied
        kids = [spawn_tied([sys.executable, "-c", "import time; time.sleep(120)"]) for _ in range(2)]
        print(*[k.pid for k in kids], flush=True)
        time.sleep(120)
    """)], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    kids = [int(p) for p in parent.stdout.readline().split()]
    assert len(kids) == 2 and all(_alive(k) for k in kids)
    assert all(os.getpgid(k) == os.getpgid(parent.pid) for k in kids)  # in the parent's group: Ctrl-C reaches them
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.time() + 10
    while any(_alive(k) for k in kids) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(_alive(k) for k in kids)


def test_stop_children_terminates_what_still_runs():
    kids = [spawn_tied([sys.executable, "-c", "import time; time.sleep(120)"]) for _ in range(2)]
    done = spawn_tied([sys.executable, "-c", "pass"])
    done.wait()
    stop_children([*kids, done], timeout=5)
    assert all(k.poll() is not None for k in kids)
    with pytest.raises(ValueError, match="parent's session"):
        spawn_tied(["true"], start_new_session=True)
