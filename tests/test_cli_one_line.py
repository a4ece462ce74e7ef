"""The remaining ways to get a traceback or a misleading line, each now one line naming the problem; and every
experiment reachable as ``dt-gym exp NAME``."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dt_gym.cli_args as cli_args
from dt_gym.cli import main
from dt_gym.experiments.registry import EXPERIMENTS

ROOT = Path(__file__).resolve().parents[1]
ENV = "dt_gym/ArxLift-OpenDrawer-v0"


def one_line(capsys, argv) -> str:
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


@pytest.mark.parametrize("argv", [
    ["eval", "--env", ENV, "--episodes", "1", "--out", "{ro}/eval"],
    ["eval-wm", "--data", "{ro}/x.h5", "--models", "fk", "--out", "{ro}/wm"],
    ["exp", "refiner-sweep", "--episodes", "1", "--out", "{ro}/sweep"],
])
def test_an_output_directory_without_write_permission_is_refused_before_any_work(capsys, tmp_path, monkeypatch,
                                                                                   argv):
    ro = tmp_path / "ro"
    ro.mkdir()
    real = cli_args.os.access
    # root may write anywhere, so the test denies the permission the way a read-only mount would
    monkeypatch.setattr(cli_args.os, "access", lambda p, mode: False if Path(p) == ro else real(p, mode))
    line = one_line(capsys, [a.replace("{ro}", str(ro)) for a in argv])
    assert "no write permission" in line and str(ro) in line
    assert list(ro.iterdir()) == []


def test_experiments_report_bad_input_in_one_line_from_dt_gym_exp_and_python_m(capsys):
    assert "unknown env id 'dt_gym/Nope-v0'" in one_line(capsys, ["exp", "refiner-sweep", "--tasks", "dt_gym/Nope-v0"])
    run = subprocess.run([sys.executable, "-m", "dt_gym.experiments.refiner_sweep", "--tasks", "dt_gym/Nope-v0"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2 and len(lines) == 1 and "unknown env id" in lines[0], run.stderr
    assert "episodes must be >= 1, got 0" in one_line(capsys, ["exp", "label-candidates", "--episodes", "0",
                                                               "--out", "x"])


def test_every_experiment_module_is_listed_and_answers_help(capsys):
    modules = {p.stem for p in (ROOT / "dt_gym/experiments").glob("*.py")
               if "\ndef main(" in p.read_text() and p.stem != "registry"}
    assert modules == {m.rsplit(".", 1)[1] for m, _ in EXPERIMENTS.values()}
    for name in EXPERIMENTS:
        assert main(["exp", name, "--help"]) == 0
        assert f"dt-gym exp {name}" in capsys.readouterr().out


def test_a_damaged_train_state_on_resume_is_one_line(capsys, tmp_path):
    from training_toys import DictDataset, Linear

    from dt_gym.cli import handle_errors
    from dt_gym.training.loop import TrainConfig, train

    cfg = TrainConfig(steps=2, batch_size=32, val_every=2, image_shift=0)
    train(Linear(), DictDataset(), None, cfg, tmp_path, progress=False)
    (tmp_path / "train_state.pt").write_bytes(b"not a state")
    code = handle_errors("train-policy", lambda: train(Linear(), DictDataset(), None, cfg, tmp_path, resume=True,
                                                         progress=False))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err[-1].startswith("dt-gym train-policy: error: --resume: no readable training state")
    assert "train_state.pt cannot be read" in err[-1] and "--overwrite" in err[-1]
    assert not any("Traceback" in line for line in err)


def test_a_view_path_typo_names_the_path_not_image_shape():
    from test_byo import JOINTS, NestedEnv, arm

    from dt_gym.envs.errors import EnvError
    from dt_gym.envs.foreign import ForeignEnvAdapter

    emb = arm(("front",), state_names=[*JOINTS, *(f"v{i}" for i in range(7)), "x", "y", "z", "qw", "qx", "qy", "qz"],
              ee_state=list(range(14, 21)))
    with pytest.raises(EnvError, match=r"view 'front': no 'frnt' at 'cams/frnt'.*found \['front'\]"):
        ForeignEnvAdapter(NestedEnv(), emb, views={"front": "cams/frnt"}, state=["agent/qpos"])


def test_fk_model_of_a_users_embodiment_needs_no_config():
    from test_byo import arm

    from dt_gym.models.world_models.fk import AnalyticalFKModel

    model = AnalyticalFKModel(embodiment=arm())
    assert model.embodiment.name == "bolted_arm" and model.config.embodiment == "bolted_arm"


def test_training_data_errors_name_the_file(tmp_path):
    from test_collect_safety import _episode

    from dt_gym.data.episode import DataFormatError
    from dt_gym.data.hdf5 import EpisodeWriter
    from dt_gym.data.windows import WindowDataset
    from dt_gym.embodiment import ARX_LIFT
    from dt_gym.training.datasets import load_training_data

    path = tmp_path / "wrist_only.h5"
    with EpisodeWriter(path, {"env_id": ENV}, ARX_LIFT.to_json()) as w:
        for i in range(2):
            ep = _episode(i)
            ep.images.pop("head_rgb")
            w.add(ep)
    with pytest.raises(DataFormatError, match=r"wrist_only.h5: episodes \[0, 1\] lack the camera views \['head_rgb'\]"):
        load_training_data([path])
    empty = tmp_path / "empty.h5"
    EpisodeWriter(empty, {"env_id": ENV}, ARX_LIFT.to_json()).close()
    with pytest.raises(DataFormatError, match="empty.h5: the file holds no episodes"):
        load_training_data([empty])
    with pytest.raises(ValueError, match="check --data"):
        WindowDataset([], horizon=16)
    assert np.isfinite(0.0)


def test_eval_takes_a_device_and_checks_it_before_any_work(capsys, tmp_path):
    line = one_line(capsys, ["eval", "--env", ENV, "--episodes", "1", "--device", "cuda:7", "--out",
                             str(tmp_path / "e")])
    assert "--device" in line and not (tmp_path / "e").exists()
