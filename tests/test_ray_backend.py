"""Episodes on Ray (a local instance with 2 CPUs): the same per-episode records as the serial run, a killed worker's
episode retried and counted once, resume skipping finished cells, and no Ray import without --backend ray."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from dt_gym.backends import BackendError, LocalBackend, make_backend
from dt_gym.cli import main

pytest.importorskip("ray")
pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]
ENV = "dt_gym/ArxLift-CloseDrawer-v0"
SHORT = '{"max_episode_steps": 24}'


@pytest.fixture(scope="module")
def ray_backend():
    # workers import the test helpers by name (they inherit the environment of the driver that starts them)
    os.environ["PYTHONPATH"] = os.pathsep.join([str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")])
    backend = make_backend("ray", num_cpus=2)
    yield backend
    backend.close()


def _records(out: Path) -> list[tuple]:
    results = json.loads((out / "results.json").read_text())["results"]
    return [(r["variant"], e["seed"], e["success"], e["steps"], e["actions_digest"])
            for r in results for e in r["per_episode"]]


def test_a_ray_eval_gives_the_serial_runs_records_and_resumes_from_its_cells(ray_backend, tmp_path, capsys):
    # the default refiner: policy noise, extra samples and world-model consensus all cross process boundaries
    argv = ["eval", "--env", ENV, "--variants", "dt", "--episodes", "2", "--seed", "300000", "--env-kwargs",
            SHORT, "--threads", "1"]
    assert main([*argv, "--out", str(tmp_path / "serial"), "--num-envs", "2"]) == 0
    assert main([*argv, "--out", str(tmp_path / "ray"), "--backend", "ray"]) == 0
    serial, ray = _records(tmp_path / "serial"), _records(tmp_path / "ray")
    assert len(serial) == 2 and serial == ray
    assert len({r[-1] for r in ray}) == 2  # two different episodes, not one repeated
    # resume: a rerun with more episodes runs only the new seed
    cells = tmp_path / "ray" / "cells"
    before = {p.name: p.stat().st_mtime_ns for p in cells.glob("*.json")}
    argv[argv.index("--episodes") + 1] = "3"
    assert main([*argv, "--out", str(tmp_path / "ray"), "--backend", "ray"]) == 0
    after = {p.name: p.stat().st_mtime_ns for p in cells.glob("*.json")}
    assert len(after) == 3 and all(after[k] == v for k, v in before.items())
    assert len(_records(tmp_path / "ray")) == 3


def test_a_ray_collect_writes_the_file_a_local_collect_writes(ray_backend, tmp_path):
    from dt_gym.data.hdf5 import open_episodes

    argv = ["collect", "--env", ENV, "--episodes", "3", "--env-kwargs", '{"obs_mode": "state"}', "--noise", "high"]
    assert main([*argv, "--out", str(tmp_path / "local.h5")]) == 0
    assert main([*argv, "--out", str(tmp_path / "ray.h5"), "--backend", "ray"]) == 0
    local, ray = open_episodes(tmp_path / "local.h5"), open_episodes(tmp_path / "ray.h5")
    assert [e.meta["seed"] for e in ray] == [0, 1, 2]  # seed order, whatever order the tasks finished in
    for a, b in zip(local, ray):
        assert (a.actions == b.actions).all() and (a.state == b.state).all()


def test_a_killed_workers_item_is_retried_and_delivered_once(ray_backend, tmp_path):
    from ray_helpers import double_or_die_once

    got = []
    ray_backend.run(double_or_die_once, str(tmp_path / "died"), [0, 1, 2, 3], lambda i, r: got.append((i, r)),
                    progress=False)
    assert sorted(got) == [(0, 0), (1, 2), (2, 4), (3, 6)]  # once each, the killed one included
    assert (tmp_path / "died").is_file()  # item 1's first worker did die


def test_an_error_inside_a_task_is_its_own_error_not_retried(ray_backend):
    from ray_helpers import fail_on_two

    with pytest.raises(ValueError, match="item 2 is bad"):
        ray_backend.run(fail_on_two, None, [1, 2, 3], lambda i, r: None, progress=False)


def test_backends_fail_in_one_line_and_the_local_one_imports_no_ray(monkeypatch, tmp_path):
    with pytest.raises(BackendError, match="no Ray cluster answers at 127.0.0.1:1"):
        make_backend("ray", "127.0.0.1:1")
    with pytest.raises(BackendError, match="--address is for --backend ray"):
        make_backend("local", "127.0.0.1:1")
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(BackendError, match=r"pip install 'dt-gym\[ray\]'"):
        make_backend("ray")
    assert isinstance(make_backend("local"), LocalBackend)
    code = ("import sys; from dt_gym.cli import main; "
            f"main(['eval', '--env', '{ENV}', '--variants', 'traj', '--episodes', '1', '--env-kwargs', "
            f"'{SHORT}', '--out', sys.argv[1]]); print('ray' in sys.modules)")
    run = subprocess.run([sys.executable, "-c", code, str(tmp_path / "eval")], capture_output=True,
                         text=True, cwd=ROOT, timeout=300)
    assert run.returncode == 0 and run.stdout.strip().splitlines()[-1] == "False", run.stderr[-1500:]
