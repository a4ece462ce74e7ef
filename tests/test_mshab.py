"""The real MS-HAB ids offline: one clear error that lists every missing package and data file, no interactive
download prompt, and nothing created on disk. (No simulator needed: the checks run before anything is imported.)"""

import importlib.util
import os

import gymnasium as gym
import pytest

import dt_gym  # noqa: F401  (registers the ids)
from dt_gym.envs.maniskill import MSHAB_ENV_IDS
from dt_gym.envs.maniskill.mshab import (
    MSHABUnavailableError,
    check_mshab_available,
    missing_requirements,
    mshab_data_dir,
    required_files,
)

pytestmark = pytest.mark.maniskill


@pytest.fixture
def empty_asset_dir(tmp_path, monkeypatch):
    root = tmp_path / "ms_assets"
    root.mkdir()
    monkeypatch.setenv("MS_ASSET_DIR", str(root))
    monkeypatch.delenv("MS_SKIP_ASSET_DOWNLOAD_PROMPT", raising=False)
    return root


@pytest.mark.parametrize("env_id", sorted(MSHAB_ENV_IDS))
def test_make_raises_one_error_listing_everything_and_creates_nothing(env_id, empty_asset_dir):
    with pytest.raises(MSHABUnavailableError) as err:
        gym.make(env_id)
    msg = str(err.value)
    subtask = MSHAB_ENV_IDS[env_id]
    for _, path in required_files(subtask):
        assert str(path) in msg
    assert str(empty_asset_dir / "data" / "scene_datasets" / "replica_cad_dataset" / "rearrange" / "train" /
               "set_table") in msg
    if importlib.util.find_spec("mshab") is None:
        assert "python package mshab" in msg
    assert "download_asset" in msg and "pip install" in msg  # the commands to get it
    assert list(empty_asset_dir.iterdir()) == []  # no folders left behind
    assert "MS_SKIP_ASSET_DOWNLOAD_PROMPT" not in os.environ  # failed before touching ManiSkill at all


def test_task_plans_and_spawn_data_per_subtask(empty_asset_dir):
    names = {s: [p.relative_to(mshab_data_dir()).as_posix() for _, p in required_files(s)] for s in
             MSHAB_ENV_IDS.values()}
    assert any(p.endswith("task_plans/set_table/pick/train/013_apple.json") for p in names["pick_apple"])
    assert any(p.endswith("task_plans/set_table/pick/train/024_bowl.json") for p in names["pick_bowl"])
    assert any(p.endswith("task_plans/set_table/open/train/fridge.json") for p in names["open_fridge"])
    assert any(p.endswith("task_plans/set_table/close/train/kitchen_counter.json") for p in names["close_drawer"])
    assert any(p.endswith("spawn_data/set_table/close/train/spawn_data.pt") for p in names["close_fridge"])
    val = [p.as_posix() for _, p in required_files("open_drawer", split="val")]
    assert any(p.endswith("task_plans/set_table/open/val/kitchen_counter.json") for p in val)
    with pytest.raises(ValueError, match="split"):
        required_files("open_drawer", split="test")


def test_empty_folders_from_a_failed_download_do_not_count(empty_asset_dir):
    # ManiSkill's downloader mkdirs the target before fetching: the folders exist, the files do not
    for _, path in required_files("pick_apple"):
        path.parent.mkdir(parents=True, exist_ok=True)
    (mshab_data_dir() / "scene_datasets" / "replica_cad_dataset" / "rearrange" / "train" / "set_table").mkdir(
        parents=True)
    missing = missing_requirements("pick_apple")
    assert sum(str(p) in " ".join(missing) for _, p in required_files("pick_apple")) == 6
    assert any("scene configs" in m for m in missing)


def test_present_files_are_not_reported(empty_asset_dir):
    for _, path in required_files("close_fridge"):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("x")
    cfg = mshab_data_dir() / "scene_datasets" / "replica_cad_dataset" / "rearrange" / "train" / "set_table"
    cfg.mkdir(parents=True)
    (cfg / "episode_0.json").write_text("{}")
    missing = missing_requirements("close_fridge")
    assert all("python package" in m for m in missing)  # only packages (mshab) may still be missing
    if not missing:
        check_mshab_available("close_fridge")  # does not raise when everything is there


def test_bad_arguments_are_clear_errors(empty_asset_dir):
    with pytest.raises(ValueError, match="obs_mode"):
        gym.make("dt_gym/MSHAB-SetTable-PickApple-v0", obs_mode="depth")
    with pytest.raises(ValueError, match="num_envs"):
        gym.make("dt_gym/MSHAB-SetTable-PickApple-v0", num_envs=0)
