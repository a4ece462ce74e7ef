"""Damaged and foreign episode files: every problem is one DataFormatError naming the file, the episode group and the
dataset or attribute, on every path that reads data (open_episodes, the embodiment probe, the four data commands)."""

import json

import h5py
import numpy as np
import pytest

from dt_gym.cli import main
from dt_gym.data import DataFormatError, Episode
from dt_gym.data.hdf5 import EpisodeFile, EpisodeWriter, check_output_file, file_embodiment, open_episodes
from dt_gym.embodiment import ARX_LIFT
from dt_gym.geometry import quat_normalize
from dt_gym.training.datasets import load_training_data

ENV_INFO = {"env_id": "dt_gym/ArxLift-OpenDrawer-v0", "env_kwargs": {}, "max_episode_steps": 50}


def episode(T=20, seed=0, images=True):
    rng = np.random.default_rng(seed)
    img = (lambda: rng.integers(0, 255, (T + 1, 8, 8, 3), dtype=np.uint8)) if images else (lambda: None)
    return Episode(state=rng.normal(size=(T + 1, 25)).astype(np.float32),
                   actions=rng.uniform(-1, 1, (T, 11)).astype(np.float32),
                   ee_pose_base=np.concatenate([rng.normal(size=(T + 1, 3)),
                                                quat_normalize(rng.normal(size=(T + 1, 4)))], 1),
                   base_pose=rng.normal(size=(T + 1, 3)), success=np.arange(T) == T - 1,
                   head_rgb=img(), wrist_rgb=img(), instruction="open the drawer", task="open_drawer")


@pytest.fixture
def good(tmp_path):
    path = tmp_path / "demos.h5"
    with EpisodeWriter(path, ENV_INFO, ARX_LIFT.layout()) as w:
        for s in range(2):
            w.add(episode(seed=s))
    return path


def flip(path, dataset, n=32):
    """Invert ``n`` bytes in the middle of the first chunk of ``dataset`` (its stored, possibly compressed bytes)."""
    with h5py.File(path, "r") as f:
        info = f[dataset].id.get_chunk_info(0)
    raw = bytearray(path.read_bytes())
    start = info.byte_offset + info.size // 2 - n // 2
    for i in range(start, start + n):
        raw[i] ^= 0xFF
    path.write_bytes(bytes(raw))


@pytest.mark.parametrize("damage", ["empty", "not_hdf5", "truncated"])
def test_unopenable_files_name_the_file(good, damage):
    raw = good.read_bytes()
    good.write_bytes({"empty": b"", "not_hdf5": b"name,value\n1,2\n", "truncated": raw[:len(raw) // 2]}[damage])
    for read in (open_episodes, file_embodiment, EpisodeFile):
        with pytest.raises(DataFormatError, match=str(good)):
            read(good)


@pytest.mark.parametrize("dataset", ["traj_1/obs/head_rgb", "traj_1/obs/state", "traj_0/actions"])
def test_byte_flips_name_the_episode_and_dataset(good, dataset):
    # gzip'd images fail their decompression; plain arrays fail their Fletcher-32 checksum (instead of being read
    # as wrong numbers)
    flip(good, dataset)
    with pytest.raises(DataFormatError) as err:
        open_episodes(good)
    msg = str(err.value)
    assert str(good) in msg and dataset in msg and "damaged" in msg and "Traceback" not in msg


def test_our_layout_without_the_format_attribute_is_not_read_as_mshab(good):
    with h5py.File(good, "a") as f:
        del f.attrs["format"]
    for read in (open_episodes, file_embodiment):
        with pytest.raises(DataFormatError, match="no 'format' attribute") as err:
            read(good)
        assert "action" not in str(err.value)  # not MS-HAB's "actions has shape (T, 11), expected (T, 13)"
    with h5py.File(good, "a") as f:
        f.attrs["format"] = "somebody.else"
    with pytest.raises(DataFormatError, match="'somebody.else'"):
        open_episodes(good)


def test_broken_json_sidecar_and_attributes_name_the_file(good):
    side = good.with_suffix(".json")
    side.write_text('{"episodes": [')
    with pytest.raises(DataFormatError, match=f"{side}.*not valid JSON"):
        open_episodes(good)
    side.unlink()
    with h5py.File(good, "a") as f:
        f["traj_1"].attrs["meta"] = "{seed: 1"
    with pytest.raises(DataFormatError, match=f"{good}: attribute 'meta' of traj_1 is not valid JSON"):
        open_episodes(good)
    with h5py.File(good, "a") as f:
        f.attrs["embodiment"] = "[1, 2"
    with pytest.raises(DataFormatError, match="attribute 'embodiment' of the file is not valid JSON"):
        file_embodiment(good)
    with h5py.File(good, "a") as f:
        del f.attrs["embodiment"]
    with pytest.raises(DataFormatError, match="has no attribute 'embodiment'"):
        EpisodeFile(good)
    with h5py.File(good, "a") as f:
        f.attrs["embodiment"] = json.dumps({**ARX_LIFT.layout(), "name": "spot"})
    with pytest.raises(DataFormatError, match="'spot', which this dt_gym does not know"):
        file_embodiment(good)


def test_state_only_files_say_how_to_record_images(tmp_path):
    path = tmp_path / "state_only.h5"
    with EpisodeWriter(path, ENV_INFO, ARX_LIFT.layout()) as w:
        w.add(episode(images=False))
    with pytest.raises(DataFormatError) as err:
        load_training_data([path])
    msg = str(err.value)
    assert str(path) in msg and "obs_mode" in msg and "images=False" not in msg  # not a flag the CLI has


def test_an_interrupted_write_leaves_no_partial_episode(tmp_path, monkeypatch):
    path = tmp_path / "demos.h5"
    writer = EpisodeWriter(path, ENV_INFO, ARX_LIFT.layout())
    writer.add(episode(seed=0))
    real = EpisodeWriter._write

    def ctrl_c_halfway(self, g, ep):
        g.create_dataset("actions", data=ep.actions)
        raise KeyboardInterrupt

    monkeypatch.setattr(EpisodeWriter, "_write", ctrl_c_halfway)
    with pytest.raises(KeyboardInterrupt):
        writer.add(episode(seed=1))
    monkeypatch.setattr(EpisodeWriter, "_write", real)
    writer.add(episode(seed=2))
    writer.close()
    eps = open_episodes(path)
    assert len(eps) == 2  # traj_1 is the third episode, written cleanly where the interrupted one was
    np.testing.assert_array_equal(eps[1].state, episode(seed=2).state)
    with h5py.File(path) as f:
        assert sorted(f) == ["traj_0", "traj_1"]


def test_output_file_checks_name_the_path(tmp_path, good):
    with pytest.raises(FileExistsError, match="--overwrite"):
        check_output_file(good)
    assert check_output_file(good, overwrite=True) == good
    with pytest.raises(IsADirectoryError):
        check_output_file(tmp_path)
    (tmp_path / "afile").write_text("x")
    with pytest.raises(NotADirectoryError, match="afile"):
        check_output_file(tmp_path / "afile" / "sub" / "x.h5")
    assert check_output_file(tmp_path / "new" / "dir" / "x.h5") == tmp_path / "new" / "dir" / "x.h5"


@pytest.mark.parametrize("command", [
    ["train-wm", "--out", "{tmp}/wm"],
    ["train-policy", "--out", "{tmp}/policy"],
    ["eval-wm", "--models", "fk", "--out", "{tmp}/table"],
    ["eval-policy", "--policies", "{tmp}/nope", "--out", "{tmp}/offline"],
])
def test_data_commands_print_one_line_for_a_damaged_file(good, tmp_path, capsys, command):
    flip(good, "traj_0/obs/wrist_rgb")
    argv = [a.format(tmp=tmp_path) for a in command] + ["--data", str(good)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"dt-gym {command[0]}: error: {good}")
    assert "traj_0/obs/wrist_rgb" in err[0]


def test_a_damaged_mshab_file_names_the_episode_and_dataset(tmp_path):
    from dt_gym.data.mshab_format import write_mshab_h5

    T, rng = 12, np.random.default_rng(0)
    state = rng.normal(size=(T + 1, 42)).astype(np.float32)
    state[:, 27:31] = quat_normalize(rng.normal(size=(T + 1, 4)))  # tcp pose quaternion
    state[:, 41] = 0.0  # is_grasped
    ep = Episode(state=state, actions=rng.uniform(-1, 1, (T, 13)).astype(np.float32),
                 ee_pose_base=state[:, 24:31].astype(np.float64), base_pose=np.zeros((T + 1, 3)),
                 success=np.zeros(T, bool), head_rgb=rng.integers(0, 255, (T + 1, 8, 8, 3), dtype=np.uint8),
                 wrist_rgb=rng.integers(0, 255, (T + 1, 8, 8, 3), dtype=np.uint8))
    path = write_mshab_h5(tmp_path / "mshab.h5", [ep, ep], {"env_id": "x"})
    assert file_embodiment(path).name == "fetch_mshab" and len(open_episodes(path)) == 2
    flip(path, "traj_1/obs/sensor_data/fetch_hand/rgb")
    with pytest.raises(DataFormatError, match=f"{path}: cannot read dataset traj_1/obs/sensor_data/fetch_hand/rgb"):
        open_episodes(path)
