"""The one cell store every experiment resumes through: finished cells are never rerun, two processes never run one
cell, settings cannot be mixed, and the refiner sweep on top of it (duplicate runs, more episodes on resume)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dt_gym.experiments.cell_store import CellBusy, CellStore, StoreMismatch

ROOT = Path(__file__).resolve().parents[1]


def test_cells_are_stored_once_resumed_and_never_mixed_across_settings(tmp_path):
    store = CellStore(tmp_path, {"task": "a", "n": 3}, volatile=("threads",))
    calls = []

    def work():
        calls.append(1)
        return {"value": 7}, {"x": np.arange(3)}

    assert store.run("s1", work)["value"] == 7 and store.run("s1", work)["value"] == 7
    assert len(calls) == 1 and store.keys() == ["s1"] and store.get("s1")["code"]  # the commit that computed it
    np.testing.assert_array_equal(store.arrays("s1")["x"], np.arange(3))
    reopened = CellStore(tmp_path, {"task": "a", "n": 3, "threads": 2}, volatile=("threads",))
    assert reopened.has("s1") and reopened.records()[0]["value"] == 7
    with pytest.raises(StoreMismatch, match=r"n: stored 3, now 4"):
        CellStore(tmp_path, {"task": "a", "n": 4})
    with pytest.raises(ValueError, match="letters, digits"):
        store.has("../evil")


def test_a_cell_running_in_another_process_is_skipped(tmp_path):
    store = CellStore(tmp_path, {})
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from dt_gym.experiments.cell_store import CellStore\n"
        f"s = CellStore({str(tmp_path)!r}, {{}})\n"
        "with s.claim('c'):\n    print('holding', flush=True); time.sleep(30)\n")],
        stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert holder.stdout.readline().strip() == "holding"
        with pytest.raises(CellBusy, match="being written by pid"):
            with store.claim("c"):
                pass
        assert store.run("c", lambda: ({"v": 1}, None)) is None  # left to the process running it
        assert not store.has("c")
    finally:
        holder.kill()
        holder.wait()
    assert store.run("c", lambda: ({"v": 1}, None)) == store.get("c")  # a dead holder leaves no stale lock


def _sweep(out, episodes, **kw):
    cmd = [sys.executable, "-m", "dt_gym.experiments.refiner_sweep", "--tasks", "dt_gym/ArxLift-CloseDrawer-v0",
           "--configs", "unrefined", "--episodes", str(episodes), "--seed", "300000", "--threads", "1", "--out",
           str(out)]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


@pytest.mark.slow
def test_two_sweeps_of_one_cell_run_it_once_and_a_resume_with_more_episodes_adds_only_the_missing(tmp_path):
    from dt_gym.experiments.cell_store import CellStore

    out = tmp_path / "sweep"
    # another process is running the group: hold its lock here (deterministic, unlike racing two sweeps), and a
    # sweep of the same group skips it and runs nothing
    store = CellStore(out, {"bundle": "None"})
    with store.claim("ArxLift-CloseDrawer-v0__unrefined__running"):
        second = _sweep(out, 2)
        out2, err2 = second.communicate(timeout=600)
    assert second.returncode == 0 and "skipped" in out2, err2[-1500:]
    assert not list((out / "cells").glob("*.json"))
    first = _sweep(out, 2)  # the lock released: the group runs
    out1, err1 = first.communicate(timeout=600)
    assert first.returncode == 0 and "(2 run now)" in out1, err1[-1500:]
    cells = sorted(p.name for p in (out / "cells").glob("*.json"))
    assert cells == ["ArxLift-CloseDrawer-v0__unrefined__300000.json",
                     "ArxLift-CloseDrawer-v0__unrefined__300001.json"]
    more = _sweep(out, 3)
    out3, err3 = more.communicate(timeout=600)
    assert more.returncode == 0 and "(1 run now)" in out3, err3[-1500:]
    run = subprocess.run([sys.executable, "-m", "dt_gym.experiments.refiner_sweep", "--table-only", "--out", str(out)],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0 and "(k/n)" in (out / "sweep.md").read_text()
    assert "/3)" in (out / "sweep.md").read_text()
    assert json.loads((out / "store.json").read_text())["settings"] == {"bundle": "None"}


def test_code_version_is_dirty_for_uncommitted_code_but_not_for_docs_or_tests(tmp_path):
    """A registered run's cells stay clean while its report (docs, tests) is written beside it; an uncommitted
    library edit marks them."""
    import subprocess

    from dt_gym.experiments.cell_store import code_version

    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    for f in ("dt_gym/core.py", "docs/results.md", "tests/test_x.py", "README.md"):
        (tmp_path / f).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / f).write_text("a\n")
    git("init", "-q")
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
    clean = code_version(tmp_path)
    assert len(clean) == 12 and not clean.endswith("+dirty")
    for f in ("docs/results.md", "tests/test_x.py", "README.md"):
        (tmp_path / f).write_text("b\n")
    (tmp_path / "notes.txt").write_text("untracked\n")
    assert code_version(tmp_path) == clean
    (tmp_path / "dt_gym" / "core.py").write_text("b\n")
    assert code_version(tmp_path) == clean + "+dirty"
