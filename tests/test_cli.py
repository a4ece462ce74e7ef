"""The dt-gym command line end to end at CI scale: reproduce (collect -> train both stages), eval-wm, eval, demo,
plus its error handling."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from dt_gym.cli import COMMANDS, main


def dt_gym(*args, timeout=900):
    proc = subprocess.run([sys.executable, "-m", "dt_gym.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env={"OMP_NUM_THREADS": "1", **__import__("os").environ})
    return proc


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert all(name in out for name in COMMANDS)


def test_user_errors_are_one_clear_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:  # a bad flag value fails while parsing, before any work
        main(["collect", "--env", "dt_gym/ArxLift-OpenDrawer-v0", "--episodes", "1", "--out",
              str(tmp_path / "x.h5"), "--env-kwargs", "{not json"])
    assert exit_.value.code == 2 and "argument --env-kwargs: is not valid JSON" in capsys.readouterr().err
    assert main(["train-wm", "--data", str(tmp_path / "missing.h5"), "--out", str(tmp_path / "wm")]) == 2
    assert "missing.h5" in capsys.readouterr().err
    assert main(["eval", "--env", "dt_gym/ArxLift-OpenDrawer-v0", "--variants", "best"]) == 2
    assert "unknown variants" in capsys.readouterr().err


def test_envs_listing(capsys):
    assert main(["envs", "--backend", "pybullet"]) == 0
    assert "dt_gym/ArxLift-PickPlace-v0" in capsys.readouterr().out


@pytest.fixture(scope="module")
def ci_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce_ci")
    proc = dt_gym("reproduce", "--out", out, "--scale", "ci", "--workers", "1")
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


@pytest.mark.slow
def test_reproduce_ci_scale_writes_every_stage(ci_run):
    summary = json.loads((ci_run / "reproduce_summary.json").read_text())
    assert len(summary["demos"]) == 3 and len(summary["wm_data"]) == 9 and len(summary["heldout"]) == 9
    for ck in ("policy_traj", "policy_action_only", "world_model"):
        assert (ci_run / ck / "model.safetensors").is_file() and (ci_run / ck / "train_summary.json").is_file()
        # each checkpoint's own training time (kept across resumed or ship-only calls, unlike total_seconds)
        own = json.loads((ci_run / ck / "train_summary.json").read_text())["seconds"]
        assert summary["training_seconds"][ck] == own > 0
    side = json.loads((ci_run / "data" / "wm_pick_place_high.json").read_text())
    assert side["episodes"][0]["noise"]["action_std"] > 0
    # the CI scale cuts episodes short (a run through every stage, not a dataset), and the files say so
    assert side["env_info"]["max_episode_steps"] == 60 and side["episodes"][0]["elapsed_steps"] <= 60


@pytest.mark.slow
def test_eval_wm_and_closed_loop_eval_on_the_ci_checkpoints(ci_run, tmp_path):
    data = sorted(str(p) for p in (ci_run / "data").glob("heldout_*.h5"))
    wm = ci_run / "world_model"
    proc = dt_gym("eval-wm", "--data", *data, "--models", "fk", wm, wm, "--windows", "64", "--out", tmp_path / "wm")
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((tmp_path / "wm" / "table.json").read_text())
    table = result["summary"]
    # reproduce trains the kinematic-prior GRU (the shipped default), so its row is "gru_prior"; the same
    # architecture given twice keeps both rows (the second named by its path) instead of overwriting one
    assert set(table) == {"fk", "gru_prior", f"gru_prior ({wm})"} and table["gru_prior"]["windows"] == 64
    assert table["gru_prior"]["xyz_ade"] == table[f"gru_prior ({wm})"]["xyz_ade"]
    # ... and its value head (reproduce trains one) is ranked on the same windows
    assert result["value_ranking"]["gru_prior"]["windows"] == 64
    assert (tmp_path / "wm" / "trajectories.png").stat().st_size > 10_000
    proc = dt_gym("eval", "--env", "dt_gym/ArxLift-CloseDrawer-v0", "--policy", ci_run, "--variants",
                  "action_only,traj,dt,random", "--episodes", "1", "--num-envs", "1", "--candidates", "4",
                  "--env-kwargs", '{"image_size": 64, "max_episode_steps": 10}', "--out", tmp_path / "eval")
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads((tmp_path / "eval" / "results.json").read_text())["results"]
    assert [r["variant"] for r in res] == ["action_only", "traj", "dt", "random"]
    assert all(r["episodes"] == 1 and r["per_episode"][0]["steps"] == 10 for r in res)
    assert res[2]["timing_ms_per_replan"]["world_model"] > 0
    assert "DT (trajectory-guided + world-model refiner)" in (tmp_path / "eval" / "results.md").read_text()


@pytest.mark.slow
def test_demo_on_the_ci_checkpoints(ci_run, tmp_path):
    proc = dt_gym("demo", "--checkpoints", ci_run, "--episodes", "1", "--num-envs", "1", "--max-steps", "24",
                  "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads((tmp_path / "results.json").read_text())["results"]
    assert [r["per_episode"][0]["steps"] for r in res] == [24, 24, 24]  # the CI policies never finish early
    assert (tmp_path / "dt_episode_0.mp4").stat().st_size > 10_000
    assert (tmp_path / "refinement.png").is_file() and (tmp_path / "results.md").is_file()
    assert Path(tmp_path / "results.json").is_file()


@pytest.mark.slow
def test_collect_policy_rollouts_for_stage_two(ci_run, tmp_path):
    out = tmp_path / "rollouts.h5"
    proc = dt_gym("collect", "--env", "dt_gym/ArxLift-OpenDrawer-v0", "--episodes", "2", "--out", out, "--policy",
                  ci_run / "policy_traj", "--env-kwargs", '{"image_size": 64, "max_episode_steps": 12}')
    assert proc.returncode == 0, proc.stderr[-3000:]
    side = json.loads(out.with_suffix(".json").read_text())
    assert [e["source"] for e in side["episodes"]] == ["policy", "policy"]
    assert all(e["elapsed_steps"] == 12 for e in side["episodes"])
    from dt_gym.data.hdf5 import EpisodeFile

    with EpisodeFile(out) as f:
        ep = f.episode(0)
        assert ep.head_rgb.shape == (13, 64, 64, 3) and abs(ep.actions).max() <= 1.0


@pytest.mark.slow
def test_eval_policy_offline_metrics_on_the_ci_checkpoints(ci_run, tmp_path):
    data = sorted(str(p) for p in (ci_run / "data").glob("heldout_*_low.h5"))
    proc = dt_gym("eval-policy", "--data", *data, "--policies", ci_run / "policy_traj", ci_run / "policy_action_only",
                  "--windows", "32", "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = json.loads((tmp_path / "policy_offline.json").read_text())["rows"]
    traj, action_only = rows["policy_traj (trajectory-guided)"], rows["policy_action_only (action-only)"]
    assert traj["windows"] == action_only["windows"] == 32
    assert 0 < traj["action_mse"] < 4 and 0 < traj["xyz_ade"] < 1 and "xyz_ade" not in action_only
    proc = dt_gym("eval-policy", "--data", *data, "--policies", ci_run / "policy_traj", "--execute", "99",
                  "--out", tmp_path / "bad")
    assert proc.returncode == 2 and "execute must be in [1, 16]" in proc.stderr
    # two runs' checkpoints of the same name (runs/a/policy_traj, runs/b/policy_traj) get a row each, by path
    other = tmp_path / "other" / "policy_traj"
    shutil.copytree(ci_run / "policy_traj", other)
    proc = dt_gym("eval-policy", "--data", *data, "--policies", ci_run / "policy_traj", other, "--windows", "8",
                  "--out", tmp_path / "two")
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = json.loads((tmp_path / "two" / "policy_offline.json").read_text())["rows"]
    assert sorted(rows) == sorted(f"{p} (trajectory-guided)" for p in (ci_run / "policy_traj", other))
    a, b = (rows[f"{p} (trajectory-guided)"]["action_mse"] for p in (ci_run / "policy_traj", other))
    assert a == b  # the same weights, the same windows
    proc = dt_gym("eval-policy", "--data", *data, "--policies", other, other, "--out", tmp_path / "dup")
    assert proc.returncode == 2 and "more than once" in proc.stderr and not (tmp_path / "dup").exists()


@pytest.mark.slow
def test_reproduce_data_only_collects_and_trains_nothing(tmp_path):
    proc = dt_gym("reproduce", "--out", tmp_path, "--scale", "ci", "--tasks", "close_drawer", "--workers", "1",
                  "--data-only")
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((tmp_path / "reproduce_summary.json").read_text())
    assert summary["checkpoints"] == {} and len(summary["demos"]) == 1 and len(summary["wm_data"]) == 3
    assert all(Path(p).is_file() for p in summary["demos"] + summary["wm_data"] + summary["heldout"])
    assert not (tmp_path / "policy_traj").exists() and not (tmp_path / "world_model").exists()
    proc = dt_gym("reproduce", "--out", tmp_path, "--scale", "ci", "--data-only", "--ship")
    assert proc.returncode == 2 and "--ship needs trained checkpoints" in proc.stderr
    # the same data, then only the trajectory-guided policy (and the world model): the collected files are reused
    before = {p: Path(p).stat().st_mtime for p in summary["demos"] + summary["wm_data"]}
    proc = dt_gym("reproduce", "--out", tmp_path, "--scale", "ci", "--tasks", "close_drawer", "--workers", "1",
                  "--policies", "traj")
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((tmp_path / "reproduce_summary.json").read_text())
    assert sorted(summary["checkpoints"]) == ["policy_traj", "world_model"]
    assert (tmp_path / "policy_traj" / "model.safetensors").is_file() and not (tmp_path / "policy_action_only").exists()
    assert before == {p: Path(p).stat().st_mtime for p in before}
