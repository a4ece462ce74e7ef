"""Every example script runs (tiny settings) against the shipped checkpoints."""

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def load(name):
    spec = importlib.util.spec_from_file_location(name.removesuffix(".py"), EXAMPLES / name)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_example_has_a_test():
    tested = {"01_make_env_and_run_dt.py", "02_refine_a_foreign_policy.py", "03_stable_baselines3.py",
              "04_gymnasium_wrapper_stack.py", "05_bring_your_own_robot.py", "06_refine_a_lerobot_policy.py",
              "07_modular_camera_policy.py", "08_refine_toward_a_reference.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_refine_toward_a_reference(capsys):
    result = load("08_refine_toward_a_reference.py").main(["--episodes", "1", "--max-steps", "16"])
    out = capsys.readouterr().out
    assert "episode 0 (seed 300000): unrefined " in out and "toward the reference: " in out
    assert set(result) == {"unrefined", "toward the reference"} and all(v in (0, 1) for v in result.values())


@pytest.mark.slow
def test_make_env_and_run_dt(capsys):
    load("01_make_env_and_run_dt.py").main(["--episodes", "1", "--max-steps", "16"])
    out = capsys.readouterr().out
    assert "episode 0: success=" in out and "world_model_ms" in out and "/1 successes on" in out


@pytest.mark.slow
def test_refine_a_foreign_policy(capsys):
    load("02_refine_a_foreign_policy.py").main(["--max-chunks", "2"])
    out = capsys.readouterr().out
    assert out.count("chose candidate") == 2 and "/8," in out  # the default: proposal + 7 policy samples


@pytest.mark.slow
def test_stable_baselines3(capsys):
    load("03_stable_baselines3.py").main(["--episodes", "2", "--max-steps", "16"])
    out = capsys.readouterr().out
    assert "over 2 episodes" in out and "refined chunk indices" in out


@pytest.mark.slow
def test_gymnasium_wrapper_stack(tmp_path):
    info = load("04_gymnasium_wrapper_stack.py").main(["--max-chunks", "2", "--video-dir", str(tmp_path)])
    assert "is_success" in info
    assert list(tmp_path.glob("*.mp4")), "RecordVideo wrote no video"


@pytest.mark.slow
def test_refine_a_lerobot_policy(capsys):
    info = load("06_refine_a_lerobot_policy.py").main(["--max-chunks", "2"])
    out = capsys.readouterr().out
    assert out.count("chose candidate") == 2 and "/8 " in out and "is_success" in info


def test_modular_camera_policy(capsys, tmp_path):
    assert load("07_modular_camera_policy.py").main(["--episodes", "1", "--max-steps", "16", "--video",
                                                     str(tmp_path)]) in (0, 1)
    out = capsys.readouterr().out
    assert out.count("estimated fruit_x") == 2 and "/1 successes on dt_gym/ArxLift-PickPlace-v0" in out
    assert (tmp_path / "modular_pick_place_0.mp4").stat().st_size > 0 and "wrote" in out


@pytest.fixture(autouse=True)
def _small_torch():
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.mark.slow
@pytest.mark.maniskill
def test_bring_your_own_robot(tmp_path, capsys):
    from dt_gym.envs.maniskill.device import render_device_unavailable

    if render_device_unavailable() is not None:
        pytest.skip(render_device_unavailable())
    table = load("05_bring_your_own_robot.py").main(["--episodes", "2", "--steps", "4", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert set(table) == {"fk", "gru_prior"} and all(v > 0 for v in table.values())
    assert out.count("refined chunk: chose candidate") >= 1 and (tmp_path / "world_model" / "config.json").is_file()
