"""The command line as a new user meets it: every bad input is one line and a non-zero exit (a traceback only with
--debug), checks run before any work, nothing already on disk is lost, and Ctrl-C stops collect at once."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import pytest

from dt_gym.bundle import resolve_bundle
from dt_gym.cli import main
from dt_gym.envs.errors import EnvError

ENV = "dt_gym/ArxLift-OpenDrawer-v0"
STATE = '{"obs_mode": "state"}'


def one_line_error(capsys, argv) -> str:
    """Run ``dt-gym argv`` in-process; assert exit 2 and exactly one line on stderr, and return that line."""
    try:
        code = main(argv)
    except SystemExit as e:  # a bad flag value fails while parsing
        code = e.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert err[0].startswith(f"dt-gym {argv[0]}") and ": error: " in err[0]  # "dt-gym exp NAME: error: ..."
    return err[0]


@pytest.fixture
def no_mshab(tmp_path, monkeypatch):
    monkeypatch.setenv("MS_ASSET_DIR", str(tmp_path / "no_assets"))  # whatever this machine has installed


def test_debug_flag_and_env_var_show_the_traceback(tmp_path, monkeypatch):
    argv = ["collect", "--env", "dt_gym/Nope-v0", "--episodes", "1", "--out", str(tmp_path / "x.h5")]
    with pytest.raises(EnvError, match="unknown env id"):
        main(["--debug", *argv])
    with pytest.raises(EnvError):
        main([*argv, "--debug"])  # after the command, too
    monkeypatch.setenv("DT_GYM_DEBUG", "1")
    with pytest.raises(EnvError):
        main(argv)


@pytest.mark.parametrize("command", [
    ["collect", "--episodes", "1", "--out", "{tmp}/x.h5"],
    ["eval", "--episodes", "1", "--out", "{tmp}/eval"],
])
@pytest.mark.parametrize("env_id, expect", [("dt_gym/Nope-v0", "unknown env id 'dt_gym/Nope-v0'"),
                                            ("ArxLift-OpenDrawer-v0", "unknown env id"),
                                            ("dt_gym/MSHAB-SetTable-PickApple-v0", "MS-HAB set_table pick_apple is "
                                                                                   "not available here")])
def test_env_ids_that_cannot_be_made_are_one_line(capsys, tmp_path, no_mshab, command, env_id, expect):
    argv = [a.format(tmp=tmp_path) for a in command] + ["--env", env_id]
    assert expect in one_line_error(capsys, argv)
    assert not (tmp_path / "x.h5").exists() and not (tmp_path / "eval").exists()


@pytest.mark.parametrize("argv, expect", [
    (["eval", "--env", ENV, "--episodes", "0"], "--episodes: must be an integer >= 1, got 0"),
    (["eval", "--env", ENV, "--episodes", "-2"], "--episodes: must be an integer >= 1, got -2"),
    (["eval", "--env", ENV, "--num-envs", "0"], "--num-envs: must be an integer >= 1"),
    (["eval", "--env", ENV, "--video", "-1"], "--video: must be an integer >= 0"),
    (["eval", "--env", ENV, "--variants", ""], "--variants '' names no variant"),
    (["eval", "--env", ENV, "--variants", " , "], "names no variant"),
    (["eval", "--env", ENV, "--env-kwargs", "[1]"], "--env-kwargs: must be a JSON object"),
    (["eval", "--env", ENV, "--variants", "traj,dt_paper", "--source", "policy"],
     "--variants dt_paper: variant 'dt_paper' sets source='policy' -> 'perturb' itself"),
    (["exp", "ablation", "--variants", "random_policy", "--num-candidates", "8"], "sets num_candidates=8 -> 16"),
    (["eval", "--env", ENV, "--variants", "random", "--rule", "margin"], "sets rule='margin' -> 'random' itself"),
    (["eval", "--env", ENV, "--variants", "dt", "--rule", "random"], "rule='random' picks without predictions"),
    (["collect", "--env", ENV, "--episodes", "1", "--out", "x.h5", "--workers", "0"], "--workers: must be an int"),
    (["collect", "--env", ENV, "--episodes", "1", "--out", "x.h5", "--env-kwargs", "[1]"], "a JSON list"),
    (["collect", "--env", ENV, "--episodes", "1", "--out", "x.h5", "--env-kwargs", '{"colour": 1}'],
     "does not accept env kwargs ['colour']"),
    (["train-wm", "--data", "d.h5", "--out", "wm", "--threads", "0"], "--threads: must be an integer >= 1"),
    (["train-wm", "--data", "d.h5", "--out", "wm", "--device", "banana"], "'banana' is not a torch device"),
    (["train-policy", "--data", "d.h5", "--out", "p", "--steps", "0"], "--steps: must be an integer >= 1"),
    (["eval-wm", "--data", "d.h5", "--models", "fk", "--out", "t", "--windows", "-1"], "--windows: must be an"),
])
def test_bad_flag_values_are_one_line(capsys, tmp_path, monkeypatch, argv, expect):
    monkeypatch.chdir(tmp_path)
    assert expect in one_line_error(capsys, argv)


def test_cuda_on_a_cpu_torch_is_one_line(capsys, tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this torch can use CUDA")
    line = one_line_error(capsys, ["train-wm", "--data", "d.h5", "--out", str(tmp_path / "wm"), "--device", "cuda"])
    assert "cannot use CUDA" in line and "cpu" in line


def test_training_checks_the_device_before_reading_data(tmp_path):
    from dt_gym.training.train_world_model import train_world_model

    with pytest.raises(ValueError, match="not a torch device"):  # not "missing.h5 not found" after loading
        train_world_model([str(tmp_path / "missing.h5")], tmp_path / "wm", device="banana")


def test_collect_checks_out_before_building_the_env(capsys, tmp_path, monkeypatch):
    import dt_gym.data.collect as collect

    def no_env(*a, **k):
        raise AssertionError("the env was built before --out was checked")

    monkeypatch.setattr(collect, "_make_env", no_env)
    out = tmp_path / "demos.h5"
    out.write_bytes(b"precious")
    base = ["collect", "--env", ENV, "--episodes", "1", "--env-kwargs", STATE, "--out"]
    assert "exists; pass overwrite=True (--overwrite)" in one_line_error(capsys, [*base, str(out)])
    assert out.read_bytes() == b"precious"
    assert "is a directory" in one_line_error(capsys, [*base, str(tmp_path)])
    assert "is a file, not a directory" in one_line_error(capsys, [*base, str(out / "sub" / "x.h5")])


def fake_run(path):
    path.mkdir()
    for name in ("config.json", "model.safetensors"):
        (path / name).write_text("keep me")
    return path


@pytest.mark.parametrize("command", ["train-wm", "train-policy"])
def test_training_refuses_an_existing_checkpoint_before_any_work(capsys, tmp_path, command):
    run = fake_run(tmp_path / "run")
    missing = str(tmp_path / "missing.h5")  # were the data read first, the error would name this file
    line = one_line_error(capsys, [command, "--data", missing, "--out", str(run)])
    assert "already holds a run" in line and "--overwrite" in line and "--resume" in line
    assert (run / "model.safetensors").read_text() == "keep me"
    shipped = resolve_bundle()
    ckpt = shipped.world_model if command == "train-wm" else shipped.policy_traj
    assert "already holds a run" in one_line_error(capsys, [command, "--data", missing, "--out", str(ckpt)])
    (tmp_path / "file").write_text("x")
    assert "is a file; a checkpoint is a directory" in one_line_error(
        capsys, [command, "--data", missing, "--out", str(tmp_path / "file")])
    assert "--resume" in one_line_error(capsys, [command, "--data", missing, "--out", str(tmp_path / "new"),
                                                 "--resume"])
    # --overwrite passes the check (and then the missing data file is what fails)
    assert "missing.h5" in one_line_error(capsys, [command, "--data", missing, "--out", str(run), "--overwrite"])


def test_eval_with_only_a_world_model_keeps_the_shipped_policies(capsys, tmp_path, monkeypatch):
    import dt_gym.evaluation.closed_loop as closed_loop
    import dt_gym.evaluation.eval_cli as eval_cli
    from dt_gym.policy import DreamTrajectoryPolicy

    shipped = resolve_bundle()
    wm = tmp_path / "my_world_model"
    shutil.copytree(shipped.world_model, wm)
    action_only = tmp_path / "my_action_only"
    shutil.copytree(shipped.policy_action_only, action_only)
    used = []
    real = DreamTrajectoryPolicy.from_bundle.__func__

    def from_bundle(cls, bundle, variant, **kw):
        used.append((variant, bundle))
        return real(cls, bundle, variant, **kw)

    monkeypatch.setattr(DreamTrajectoryPolicy, "from_bundle", classmethod(from_bundle))
    monkeypatch.setattr(eval_cli, "evaluate_variant",
                        lambda policy, env_id, *a, **k: closed_loop.VariantResult(env_id, policy.variant))
    out = tmp_path / "eval"
    argv = ["eval", "--env", ENV, "--variants", "dt,action_only", "--episodes", "1", "--env-kwargs", STATE,
            "--out", str(out)]
    assert main([*argv, "--world-model", str(wm)]) == 0
    assert [(v, b.policy_traj, b.world_model) for v, b in used] == [
        ("dt", shipped.policy_traj, wm), ("action_only", shipped.policy_traj, wm)]
    assert used[1][1].policy_action_only == shipped.policy_action_only
    used.clear()
    assert main([*argv, "--action-only-policy", str(action_only)]) == 0
    assert [(b.policy_traj, b.policy_action_only, b.world_model) for _, b in used] == [
        (shipped.policy_traj, action_only, shipped.world_model)] * 2
    assert [r["variant"] for r in json.loads((out / "results.json").read_text())["results"]] == ["dt", "action_only"]


def _as_from_a_terminal():
    """Child signal state of a command typed in a terminal: SIGINT delivered and handled. A child inherits its
    parent's blocked signals and ignored dispositions, and inside a long pytest run (threads of earlier tests'
    libraries) SIGINT could arrive blocked or ignored, so the Ctrl-C below would never reach dt-gym."""
    signal.pthread_sigmask(signal.SIG_SETMASK, [])
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_stops_a_parallel_collect_at_once_and_keeps_the_episodes(tmp_path):
    # enough episodes (~100 s of work) that the interrupt lands mid-run even on an idle machine: with 40, the
    # pool could deliver them all between the first sidecar write and the signal
    out = tmp_path / "demos.h5"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "dt_gym.cli", "collect", "--env", ENV, "--episodes", "2000",
                             "--workers", "2", "--out", str(out), "--env-kwargs",
                             '{"obs_mode": "state", "max_episode_steps": 20}'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=_as_from_a_terminal)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # wait until the workers have delivered an episode
            try:
                if json.loads(out.with_suffix(".json").read_text())["episodes"]:
                    break
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=20)  # it used to join the pool: 60 s and a SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130 and "Traceback" not in stderr, stderr[-2000:]
    last = stderr.strip().splitlines()[-1]
    m = re.fullmatch(rf"interrupted after (\d+) episodes, {re.escape(str(out))} holds (\d+)", last)
    assert m and m.group(1) == m.group(2), last
    from dt_gym.data.hdf5 import open_episodes

    assert 1 <= len(open_episodes(out)) == int(m.group(1)) < 2000


def test_ctrl_c_in_a_serial_collect_keeps_the_finished_episodes(tmp_path, monkeypatch, capsys):
    import numpy as np

    import dt_gym.data.collect as collect
    from dt_gym.data import Episode
    from dt_gym.embodiment import ARX_LIFT

    class FakeEnv:
        spec = None
        unwrapped = type("U", (), {"embodiment": ARX_LIFT, "make_expert": lambda self, **kw: None})()

        def close(self):
            pass

    def episode(env, seed, source):
        if seed == 2:
            raise KeyboardInterrupt  # Ctrl-C in the middle of the third episode
        T = 3
        return Episode(state=np.zeros((T + 1, 25), np.float32), actions=np.zeros((T, 11), np.float32),
                       ee_pose_base=np.tile([0.5, 0, 0.5, 1, 0, 0, 0], (T + 1, 1)), base_pose=np.zeros((T + 1, 3)),
                       success=np.zeros(T, bool))

    monkeypatch.setattr(collect, "_make_env", lambda env_id, kwargs: FakeEnv())
    monkeypatch.setattr(collect, "_episode", episode)
    out = tmp_path / "demos.h5"
    assert main(["collect", "--env", ENV, "--episodes", "5", "--out", str(out)]) == 130
    assert capsys.readouterr().err.strip().splitlines()[-1] == f"interrupted after 2 episodes, {out} holds 2"


def test_a_backend_that_is_not_installed_is_one_env_error(capsys, tmp_path):
    import gymnasium as gym

    from dt_gym.envs.errors import make_env

    def needs_missing_package(**kwargs):
        import no_such_simulator_xyz  # noqa: F401

    gym.register(id="dt_gym_test/NeedsMissing-v0", entry_point=needs_missing_package)
    try:
        with pytest.raises(EnvError, match="needs the python package 'no_such_simulator_xyz'"):
            make_env("dt_gym_test/NeedsMissing-v0")
        line = one_line_error(capsys, ["collect", "--env", "dt_gym_test/NeedsMissing-v0", "--episodes", "1",
                                       "--out", str(tmp_path / "x.h5")])
        assert "not installed" in line
    finally:
        del gym.registry["dt_gym_test/NeedsMissing-v0"]


@pytest.mark.parametrize("command", [["eval", "--env", ENV], ["eval-wm", "--data", "d.h5", "--models", "fk"],
                                     ["demo"]])
def test_an_output_directory_that_is_a_file_fails_at_parse_time(capsys, tmp_path, command):
    (tmp_path / "results").write_text("not a directory")
    assert "is a file, not a directory" in one_line_error(capsys, [*command, "--out", str(tmp_path / "results")])
