"""Damaged checkpoint directories: one CheckpointError naming the directory, the file and what is wrong (no raw
SafetensorError, AttributeError, KeyError or JSONDecodeError), and one line from the command line."""

import json
import shutil

import numpy as np
import pytest
from tiny_models import tiny_world_model

from dt_gym.checkpoint import CheckpointError
from dt_gym.cli import main
from dt_gym.embodiment import ARX_LIFT
from dt_gym.models.world_models import (
    load_world_model,
)

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A tiny GRU world-model checkpoint (weights are irrelevant: only the files matter here)."""
    return tiny_world_model(image_size=16).save_pretrained(tmp_path_factory.mktemp("ckpt") / "world_model")


@pytest.fixture
def ckpt(saved, tmp_path):
    return shutil.copytree(saved, tmp_path / "world_model")


def test_the_intact_copy_loads(ckpt):
    assert load_world_model(ckpt).config.arch == "gru"


def test_truncated_weights_name_the_file(ckpt):
    weights = ckpt / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:200])
    with pytest.raises(CheckpointError, match=f"{weights} cannot be read.*damaged"):
        load_world_model(ckpt)


def test_weights_that_are_not_safetensors_name_the_file(ckpt):
    (ckpt / "model.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError, match="model.safetensors"):
        load_world_model(ckpt)


@pytest.mark.parametrize("content, expect", [
    ("[1, 2, 3]", "config.json must hold a JSON object, got a list"),
    ("{not json", "config.json is not valid JSON"),
    ('"a string"', "must hold a JSON object, got a str"),
])
def test_config_json_that_is_not_an_object(ckpt, content, expect):
    (ckpt / "config.json").write_text(content)
    with pytest.raises(CheckpointError, match=expect) as err:
        load_world_model(ckpt)
    assert str(ckpt) in str(err.value)


@pytest.mark.parametrize("key", ["config", "embodiment", "kind"])
def test_a_missing_config_entry_is_named(ckpt, key):
    meta = json.loads((ckpt / "config.json").read_text())
    del meta[key]
    (ckpt / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=rf"config.json lacks the entries \['{key}'\]"):
        load_world_model(ckpt)


def test_an_unknown_embodiment_name_is_a_checkpoint_error(ckpt):
    meta = json.loads((ckpt / "config.json").read_text())
    meta["config"]["embodiment"] = "spot"
    (ckpt / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="'spot'") as err:  # was a bare KeyError from get_embodiment
        load_world_model(ckpt)
    assert str(ckpt) in str(err.value)


def test_a_broken_stats_json_is_harmless(ckpt):
    (ckpt / "stats.json").write_text("{ this is not json")  # a readable copy for humans; nothing reads it
    load_world_model(ckpt)
    (ckpt / "stats.json").unlink()
    load_world_model(ckpt)


def test_the_command_line_prints_one_line(ckpt, tmp_path, capsys):
    from dt_gym.data import Episode
    from dt_gym.data.hdf5 import EpisodeWriter

    T = 20
    data = tmp_path / "heldout.h5"
    with EpisodeWriter(data, {}, ARX_LIFT.layout()) as w:
        w.add(Episode(state=np.zeros((T + 1, 25), np.float32), actions=np.zeros((T, 11), np.float32),
                      ee_pose_base=np.tile([0.4, 0, 0.5, 1, 0, 0, 0], (T + 1, 1)), base_pose=np.zeros((T + 1, 3)),
                      success=np.zeros(T, bool), head_rgb=np.zeros((T + 1, 16, 16, 3), np.uint8),
                      wrist_rgb=np.zeros((T + 1, 16, 16, 3), np.uint8)))
    (ckpt / "config.json").write_text("[]")
    assert main(["eval-wm", "--data", str(data), "--models", str(ckpt), "--out", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dt-gym eval-wm: error: checkpoint ") and str(ckpt) in err[0]
