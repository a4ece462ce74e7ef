"""DreamTrajectory end to end on a Fetch set-table subtask (ManiSkill 3, synthetic MS-HAB-compatible scene), at
CI scale: collect -> train both stages -> closed-loop eval of the DT and oracle variants."""

import json
import os
import subprocess
import sys

import pytest

from dt_gym.envs.maniskill.device import render_device_unavailable

pytestmark = [pytest.mark.slow, pytest.mark.maniskill, pytest.mark.skipif(render_device_unavailable() is not None,
                                                        reason=str(render_device_unavailable()))]


def dt_gym(*args, timeout=1500):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "dt_gym.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def test_fetch_collect_train_and_refine_end_to_end(tmp_path):
    run = tmp_path / "fetch"
    dt_gym("reproduce", "--suite", "fetch", "--scale", "ci", "--tasks", "open_drawer", "--workers", "1",
           "--out", run)
    summary = json.loads((run / "reproduce_summary.json").read_text())
    assert summary["suite"] == "fetch" and list(summary["tasks"]) == ["open_drawer"]
    layout = json.loads((run / "world_model" / "config.json").read_text())["embodiment"]
    assert layout["name"] == "fetch_mshab" and len(layout["action_names"]) == 13
    out = tmp_path / "eval"
    dt_gym("eval", "--env", "dt_gym/FetchSetTable-OpenDrawer-v0", "--policy", run, "--variants", "dt,oracle",
           "--episodes", "1", "--num-envs", "1", "--candidates", "3",
           "--env-kwargs", '{"image_size": 64, "max_episode_steps": 12}', "--out", out)
    res = json.loads((out / "results.json").read_text())["results"]
    assert [r["variant"] for r in res] == ["dt", "oracle"]
    assert all(r["episodes"] == 1 and r["per_episode"][0]["steps"] == 12 for r in res)
    assert res[0]["timing_ms_per_replan"]["world_model"] > 0
