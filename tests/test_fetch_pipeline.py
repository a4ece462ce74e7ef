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


def eval_one_episode(env_id: str, run, variants: str, steps: int, out) -> list[dict]:
    """``dt-gym eval`` of one short episode per variant (3 candidates); its ``results.json`` rows."""
    dt_gym("eval", "--env", env_id, "--policy", run, "--variants", variants, "--episodes", "1", "--num-envs", "1",
           "--candidates", "3", "--env-kwargs", json.dumps({"image_size": 64, "max_episode_steps": steps}),
           "--out", out)
    return json.loads((out / "results.json").read_text())["results"]


def test_fetch_collect_train_and_refine_end_to_end(tmp_path):
    run = tmp_path / "fetch"
    dt_gym("reproduce", "--suite", "fetch", "--scale", "ci", "--tasks", "open_drawer", "--workers", "1",
           "--out", run)
    summary = json.loads((run / "reproduce_summary.json").read_text())
    assert summary["suite"] == "fetch" and list(summary["tasks"]) == ["open_drawer"]
    layout = json.loads((run / "world_model" / "config.json").read_text())["embodiment"]
    assert layout["name"] == "fetch_mshab" and len(layout["action_names"]) == 13
    res = eval_one_episode("dt_gym/FetchSetTable-OpenDrawer-v0", run, "dt,oracle", 12, tmp_path / "eval")
    assert [r["variant"] for r in res] == ["dt", "oracle"]
    assert all(r["episodes"] == 1 and r["per_episode"][0]["steps"] == 12 for r in res)
    assert res[0]["timing_ms_per_replan"]["world_model"] > 0 and res[0]["timing_ms_per_replan"]["oracle_replay"] == 0
    # the oracle's simulator replays are reported as such, not as world-model time
    assert res[1]["timing_ms_per_replan"]["oracle_replay"] > 0 and res[1]["timing_ms_per_replan"]["world_model"] == 0


def test_pick_cube_cli_loop_on_a_user_defined_embodiment(tmp_path):
    """The whole loop from the command line on ManiSkill's own PickCube-v1 (a robot dt_gym does not ship): every
    stage must take the embodiment from the data files (train-policy once looked it up among the shipped ones)."""
    run = tmp_path / "pick_cube"
    dt_gym("reproduce", "--suite", "pick_cube_joint", "--scale", "ci", "--workers", "1", "--out", run)
    for ckpt in ("policy_traj", "policy_action_only", "world_model"):
        layout = json.loads((run / ckpt / "config.json").read_text())["embodiment"]
        assert layout["name"] == "panda_joint_delta" and len(layout["action_names"]) == 8, ckpt
        assert layout["image_keys"] == ["base_camera"] and layout["base_model"] == "fixed", ckpt
    res = eval_one_episode("dt_gym/PickCube-JointDelta-v0", run, "action_only,dt", 16, tmp_path / "eval")
    assert [r["variant"] for r in res] == ["action_only", "dt"]
    assert all(r["episodes"] == 1 and r["per_episode"][0]["steps"] == 16 for r in res)
    assert res[1]["timing_ms_per_replan"]["world_model"] > 0
