"""MS-HAB's demo h5 layout: written by our recorder from real episodes of the synthetic Fetch scene, read back
as Episodes; corrupt or mismatched files raise DataFormatError naming the file and field."""

import json

import gymnasium as gym
import h5py
import numpy as np
import pytest

import dt_gym  # noqa: F401
from dt_gym.data.collect import record_episode
from dt_gym.data.episode import DataFormatError, Episode
from dt_gym.data.mshab_format import MSHABEpisodeWriter, read_mshab_h5, write_mshab_h5
from dt_gym.envs.maniskill.device import render_device_unavailable
from dt_gym.geometry import se2_compose, se2_inverse

pytestmark = [pytest.mark.maniskill, pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning"),
              pytest.mark.skipif(render_device_unavailable() is not None, reason=str(render_device_unavailable()))]

ENV_ID = "dt_gym/FetchSetTable-PickBowl-v0"
STEPS = 14


@pytest.fixture(scope="module")
def episodes():
    """Two real expert episodes (32x32 camera images), cut to the first STEPS steps (the base is driving)."""
    env = gym.make(ENV_ID, image_size=32)
    eps = []
    for seed in (0, 1):
        holder = {}

        def act(obs, info, holder=holder, seed=seed):
            if "expert" not in holder:
                holder["expert"] = env.unwrapped.make_expert(seed=seed)
            return holder["expert"].act(obs, info)

        eps.append(record_episode(env, act, seed, max_steps=STEPS, meta={"source": "expert"}))
    env.close()
    return eps


@pytest.fixture
def written(episodes, tmp_path):
    path = tmp_path / "pick_bowl.h5"
    info = {"env_id": ENV_ID, "env_kwargs": {"image_size": 32}, "max_episode_steps": 200}
    write_mshab_h5(path, episodes, info, source_desc="scripted expert")
    return path


def test_layout_matches_mshab(written):
    with h5py.File(written, "r") as f:
        g = f["traj_0"]
        assert g["obs/agent/qpos"].shape == (STEPS + 1, 12) and g["obs/agent/qvel"].dtype == np.float32
        assert g["obs/extra/tcp_pose_wrt_base"].shape == (STEPS + 1, 7)
        assert g["obs/extra/obj_pose_wrt_base"].shape == (STEPS + 1, 7)
        assert g["obs/extra/goal_pos_wrt_base"].shape == (STEPS + 1, 3)
        assert g["obs/extra/is_grasped"].dtype == bool
        assert g["obs/sensor_data/fetch_head/rgb"].shape == (STEPS + 1, 32, 32, 3)
        assert g["obs/sensor_data/fetch_hand/rgb"].compression == "gzip"
        assert g["actions"].shape == (STEPS, 13)
        for k in ("terminated", "truncated", "success", "fail"):
            assert g[k].shape == (STEPS,) and g[k].dtype == bool
    side = json.loads(written.with_suffix(".json").read_text())
    assert side["env_info"]["env_id"] == ENV_ID and len(side["episodes"]) == 2
    assert {"episode_id", "episode_seed", "control_mode", "elapsed_steps", "success_once", "success_at_end",
            "fail"} <= set(side["episodes"][1]) and side["episodes"][1]["episode_seed"] == 1


def test_round_trip(written, episodes):
    back = read_mshab_h5(written)
    assert len(back) == 2
    for ep, rd in zip(episodes, back):
        np.testing.assert_array_equal(rd.state, ep.state)
        np.testing.assert_array_equal(rd.actions, ep.actions)
        np.testing.assert_array_equal(rd.head_rgb, ep.head_rgb)
        np.testing.assert_array_equal(rd.wrist_rgb, ep.wrist_rgb)
        np.testing.assert_allclose(rd.ee_pose_base, ep.ee_pose_base, atol=1e-6)
        np.testing.assert_array_equal(rd.base_pose, ep.base_pose)
        np.testing.assert_array_equal(rd.success, ep.success)
        assert rd.instruction == "Pick up the bowl from the drawer." and rd.task == "pick_bowl"
        assert rd.meta["base_pose_source"] == "recorded" and len(rd.meta["fail"]) == STEPS
    assert read_mshab_h5(written, images=False)[0].head_rgb is None


def test_missing_base_pose_is_integrated_from_the_base_commands(written, episodes):
    with h5py.File(written, "a") as f:  # what a file recorded by MS-HAB itself looks like
        for k in ("traj_0", "traj_1"):
            del f[f"{k}/obs/extra/base_pose"]
            del f[k].attrs["instruction"]
    back = read_mshab_h5(written, instruction="pick it")
    for ep, rd in zip(episodes, back):
        assert rd.meta["base_pose_source"].startswith("integrated") and rd.instruction == "pick it"
        np.testing.assert_array_equal(rd.base_pose[0], np.zeros(3))
        true_rel = se2_compose(se2_inverse(ep.base_pose[0]), ep.base_pose[-1])
        travelled = np.linalg.norm(true_rel[:2])
        assert travelled > 0.1  # the base did move
        # the commanded unicycle overestimates a base that lags its command when starting from rest (measured
        # ~20% over these 0.7 s), but it follows the same path
        assert np.linalg.norm(rd.base_pose[-1, :2] - true_rel[:2]) < 0.3 * travelled
        assert abs(rd.base_pose[-1, 2] - true_rel[2]) < 0.1


def test_corrupt_and_mismatched_files(written, tmp_path):
    with h5py.File(written, "a") as f:
        del f["traj_1/obs/agent/qvel"]
    with pytest.raises(DataFormatError, match=r"pick_bowl\.h5: missing dataset traj_1/obs/agent/qvel"):
        read_mshab_h5(written)
    with h5py.File(written, "a") as f:
        f["traj_1/obs/agent/qvel"] = np.zeros((3, 12), np.float32)
    with pytest.raises(DataFormatError, match=r"traj_1/obs/agent/qvel has shape \(3, 12\)"):
        read_mshab_h5(written)
    side = written.with_suffix(".json")
    data = json.loads(side.read_text())
    data["episodes"] = data["episodes"][:1]
    side.write_text(json.dumps(data))
    with pytest.raises(DataFormatError, match="lists 1 episodes"):
        read_mshab_h5(written)
    side.write_text("{not json")
    with pytest.raises(DataFormatError, match="not an MS-HAB sidecar"):
        read_mshab_h5(written)
    bogus = tmp_path / "bogus.h5"
    bogus.write_bytes(b"not hdf5 at all")
    with pytest.raises(DataFormatError, match="not a readable HDF5 file"):
        read_mshab_h5(bogus)
    with pytest.raises(FileNotFoundError):
        read_mshab_h5(tmp_path / "nope.h5")


def test_writer_rejects_non_fetch_episodes(tmp_path):
    T = 3
    ep = Episode(state=np.zeros((T + 1, 25), np.float32), actions=np.zeros((T, 11), np.float32),
                 ee_pose_base=np.tile([0, 0, 0, 1, 0, 0, 0.0], (T + 1, 1)), base_pose=np.zeros((T + 1, 3)),
                 success=np.zeros(T, bool))
    with MSHABEpisodeWriter(tmp_path / "x.h5", {"env_id": "arx"}) as w, pytest.raises(DataFormatError, match="Fetch"):
        w.add(ep)
    with pytest.raises(FileExistsError):
        MSHABEpisodeWriter(tmp_path / "x.h5", {})


def test_open_episodes_detects_the_layout(written):
    from dt_gym.data.hdf5 import open_episodes

    eps = open_episodes(written, images=False)
    assert len(eps) == 2 and eps[0].state.shape == (STEPS + 1, 42)
