"""Episode files under stress: two writers of one file, a file-size limit hit during collect and during a write,
a closed file read again."""

import json
import os
import resource
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from dt_gym.cli import main
from dt_gym.data import Episode
from dt_gym.data.hdf5 import EpisodeFile, EpisodeWriter, readable_episodes
from dt_gym.embodiment import ARX_LIFT
from dt_gym.geometry import quat_normalize
from dt_gym.safe_io import OutputLockedError

ROOT = Path(__file__).resolve().parents[1]
ENV = "dt_gym/ArxLift-OpenDrawer-v0"
STATE = '{"obs_mode": "state"}'
DT_GYM = [sys.executable, "-m", "dt_gym.cli"]


def _episode(seed: int, T: int = 12, size: int = 16) -> Episode:
    rng = np.random.default_rng(seed)
    img = lambda: rng.integers(0, 255, (T + 1, size, size, 3), dtype=np.uint8)  # noqa: E731  (incompressible)
    return Episode(state=rng.normal(size=(T + 1, 25)).astype(np.float32),
                   actions=rng.uniform(-1, 1, (T, 11)).astype(np.float32),
                   ee_pose_base=np.concatenate([rng.normal(size=(T + 1, 3)),
                                                quat_normalize(rng.normal(size=(T + 1, 4)))], 1),
                   base_pose=rng.normal(size=(T + 1, 3)), success=np.arange(T) == T - 1,
                   head_rgb=img(), wrist_rgb=img(), instruction="open the drawer", task="open_drawer")


def test_a_second_writer_of_one_file_is_refused(tmp_path):
    path = tmp_path / "demos.h5"
    with EpisodeWriter(path, {"env_id": ENV}, ARX_LIFT.to_json()) as w:
        w.add(_episode(0))
        with pytest.raises(OutputLockedError, match=r"demos.h5 is being written by pid"):
            EpisodeWriter(path, {"env_id": ENV}, ARX_LIFT.to_json(), overwrite=True)
        w.add(_episode(1))
    assert readable_episodes(path) == 2  # the refused writer did not truncate it
    with EpisodeWriter(path, {"env_id": ENV}, ARX_LIFT.to_json(), overwrite=True) as w:  # free again once closed
        w.add(_episode(2))
    assert readable_episodes(path) == 1


def test_two_collect_processes_on_one_out_the_second_is_one_line(tmp_path, capsys):
    out = tmp_path / "demos.h5"
    first = subprocess.Popen([*DT_GYM, "collect", "--env", ENV, "--episodes", "4", "--out", str(out),
                              "--env-kwargs", STATE], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    lock = tmp_path / ".demos.h5.lock"
    deadline = time.time() + 60
    while not (lock.is_file() and "pid" in lock.read_text()) and time.time() < deadline:
        time.sleep(0.05)
    try:
        code = main(["collect", "--env", ENV, "--episodes", "1", "--out", str(out), "--env-kwargs", STATE,
                     "--overwrite"])
        err = capsys.readouterr().err.strip().splitlines()
    finally:
        _, first_err = first.communicate(timeout=300)
    assert code == 2 and len(err) == 1 and "is being written by pid" in err[0], err
    assert first.returncode == 0, first_err
    assert readable_episodes(out) == 4  # the first run's file is whole


def _limited(limit_bytes: int):
    return lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, resource.RLIM_INFINITY))


def test_collect_under_a_file_size_limit_keeps_every_finished_episode(tmp_path):
    out = tmp_path / "demos.h5"
    run = subprocess.run([*DT_GYM, "collect", "--env", ENV, "--episodes", "30", "--out", str(out),
                          "--env-kwargs", STATE], cwd=ROOT, capture_output=True, text=True, timeout=600,
                         preexec_fn=_limited(200_000))
    lines = [line for line in run.stderr.strip().splitlines() if "error" in line or "Traceback" in line]
    assert run.returncode == 2 and len(lines) == 1, run.stderr[-2000:]
    assert "Traceback" not in run.stderr and "Exception ignored" not in run.stderr
    held = readable_episodes(out)
    assert held is not None and 0 < held < 30
    assert f"holds {held} complete episodes" in lines[0]
    sidecar = json.loads(out.with_suffix(".json").read_text())
    assert len(sidecar["episodes"]) == held


def test_an_episode_that_may_not_fit_is_never_started(tmp_path):
    """Incompressible episodes under a file-size limit: the writer reserves each episode's space before HDF5
    writes it (HDF5 crashes the process when a write of its own fails), so it stops cleanly between episodes."""
    path = tmp_path / "demos.h5"
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(ROOT / 'tests')!r})
        import dt_gym.data.hdf5 as hdf5
        from test_collect_safety import _episode
        from dt_gym.embodiment import ARX_LIFT
        w = hdf5.EpisodeWriter({str(path)!r}, {{"env_id": "x"}}, ARX_LIFT.to_json())
        try:
            for i in range(50):
                w.add(_episode(i, T=24, size=32))
        except hdf5.DiskFullError as e:
            print("HELD", e.held, "INDEX", e.index)
        w.close()
    """)
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                         preexec_fn=_limited(600_000), cwd=ROOT)
    assert run.returncode == 0 and "HELD" in run.stdout, run.stderr[-2000:]
    held, index = int(run.stdout.split()[1]), int(run.stdout.split()[3])
    assert 0 < held == index and readable_episodes(path) == held
    assert "Exception ignored" not in run.stderr and "Traceback" not in run.stderr


def test_reading_a_closed_episode_file_is_one_clear_error(tmp_path):
    path = tmp_path / "demos.h5"
    with EpisodeWriter(path, {"env_id": ENV}, ARX_LIFT.to_json()) as w:
        w.add(_episode(0))
    f = EpisodeFile(path)
    f.close()
    with pytest.raises(ValueError, match="closed"):
        f.episode(0)
    assert os.path.isfile(path)
