"""Episode files, sliding windows and their labels (synthetic episodes; env-driven collection is tested with
the envs)."""

import json

import h5py
import numpy as np
import pytest

from dt_gym.data import DataFormatError, Episode
from dt_gym.data.hdf5 import EpisodeFile, EpisodeWriter, open_episodes, sidecar_path
from dt_gym.data.windows import WindowDataset, split_episodes, window_trajectories
from dt_gym.embodiment import ARX_LIFT
from dt_gym.geometry import chunk_targets, quat_from_yaw, quat_normalize


def make_episode(T=30, seed=0, images=True, S=25, A=11):
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(0, 0.05, T + 1))
    base = np.stack([np.cumsum(rng.normal(0, 0.01, T + 1)), np.cumsum(rng.normal(0, 0.01, T + 1)), yaw], 1)
    ee = np.concatenate([rng.normal(0.4, 0.1, (T + 1, 3)), quat_normalize(rng.normal(size=(T + 1, 4)))], 1)
    img = (lambda: rng.integers(0, 255, (T + 1, 8, 8, 3), dtype=np.uint8)) if images else (lambda: None)
    return Episode(
        state=rng.normal(size=(T + 1, S)).astype(np.float32),
        actions=rng.uniform(-1, 1, (T, A)).astype(np.float32),
        ee_pose_base=ee, base_pose=base, success=np.arange(T) == T - 1,
        head_rgb=img(), wrist_rgb=img(), instruction="open the drawer", task="open_drawer", meta={"seed": seed},
    )


def test_write_read_round_trip(tmp_path):
    path = tmp_path / "demo.h5"
    eps = [make_episode(seed=s) for s in range(3)]
    with EpisodeWriter(path, {"env_id": "x", "env_kwargs": {}, "max_episode_steps": 50}, ARX_LIFT.layout()) as w:
        for ep in eps:
            w.add(ep)
    side = json.loads(sidecar_path(path).read_text())
    assert side["env_info"]["env_id"] == "x" and len(side["episodes"]) == 3
    assert side["episodes"][1]["episode_seed"] == 1 and side["episodes"][1]["success"] is True
    with EpisodeFile(path) as f:
        assert len(f) == 3
        ARX_LIFT.check_layout(f.embodiment, "dataset")
        back = f.episode(2)
        for name in ("state", "actions", "ee_pose_base", "base_pose", "success", "head_rgb", "wrist_rgb"):
            np.testing.assert_array_equal(getattr(back, name), getattr(eps[2], name).astype(getattr(back, name).dtype))
        assert back.instruction == "open the drawer" and back.meta["seed"] == 2
        assert f.episode(0, images=False).head_rgb is None
    assert len(open_episodes(path, images=False)) == 3
    with pytest.raises(FileExistsError):
        EpisodeWriter(path, {}, {})


def test_validation_names_the_field(tmp_path):
    ep = make_episode()
    ep.base_pose = ep.base_pose[:-1]
    with pytest.raises(DataFormatError, match="base_pose"):
        ep.validate()
    ep = make_episode()
    ep.state[3, 2] = np.nan
    with pytest.raises(DataFormatError, match="state contains NaN"):
        ep.validate()


def test_corrupt_files_raise_clear_errors(tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5")
    with pytest.raises(DataFormatError, match="not a readable HDF5"):
        EpisodeFile(bad)
    path = tmp_path / "demo.h5"
    with EpisodeWriter(path, {}, ARX_LIFT.layout()) as w:
        w.add(make_episode())
    with h5py.File(path, "a") as f:
        del f["traj_0/base_pose"]
    with EpisodeFile(path) as f, pytest.raises(DataFormatError, match="base_pose"):
        f.episode(0)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["format"] = "something else"
    with pytest.raises(DataFormatError, match="format"):
        EpisodeFile(other)


def test_window_labels_match_chunk_targets():
    ep = make_episode(T=40)
    starts = np.array([0, 5, 24])
    traj = window_trajectories(ep, starts, 16)
    for k, t in enumerate(starts):
        ref = chunk_targets(ep.ee_pose_base, ep.base_pose, int(t), 16)
        np.testing.assert_allclose(traj[k, :, :3], ref[:, :3], atol=1e-9)
        # same rotation up to sign, and signs aligned along the horizon
        dots = np.abs(np.sum(traj[k, :, 3:] * ref[:, 3:], -1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-9)
        assert np.all(np.sum(traj[k, 1:, 3:] * traj[k, :-1, 3:], -1) >= 0)


def test_window_dataset_items_and_stats():
    eps = [make_episode(T=30, seed=s) for s in range(2)]
    ds = WindowDataset(eps, horizon=16)
    assert len(ds) == 2 * (30 - 16 + 1)
    item = ds[20]
    assert item["head_rgb"].shape == (8, 8, 3) and item["actions"].shape == (16, 11)
    assert item["trajectory"].shape == (16, 7) and bool(item["valid"].all())
    e, t = item["episode"], item["t"]
    np.testing.assert_array_equal(item["actions"].numpy(), eps[e].actions[t:t + 16])
    np.testing.assert_array_equal(item["state"].numpy(), eps[e].state[t])
    np.testing.assert_array_equal(item["head_rgb"].numpy(), eps[e].head_rgb[t])
    padded = WindowDataset(eps, horizon=16, pad_end=True)
    assert len(padded) == 2 * 30
    last = padded[29]
    assert int(last["valid"].sum()) == 1
    stats = ds.stats()
    assert len(stats["state"]["mean"]) == 25 and len(stats["trajectory"]["std"]) == 7
    assert ds.vocabulary_text == ["open the drawer"]


def test_window_dataset_rejects_mismatch_and_missing_images():
    with pytest.raises(DataFormatError, match="widths"):
        WindowDataset([make_episode(), make_episode(S=20)])
    with pytest.raises(DataFormatError, match="images=False"):
        WindowDataset([make_episode(images=False)])
    assert len(WindowDataset([make_episode(images=False)], images=False)) > 0


def test_split_by_episode_is_seeded_and_disjoint():
    eps = [make_episode(T=20, seed=s) for s in range(10)]
    tr, va = split_episodes(eps, 0.2, seed=3)
    tr2, va2 = split_episodes(eps, 0.2, seed=3)
    assert [e.meta["seed"] for e in va] == [e.meta["seed"] for e in va2]
    assert len(va) == 2 and not {e.meta["seed"] for e in tr} & {e.meta["seed"] for e in va}


def test_yaw_only_base_motion_rotates_labels():
    # a base that turns by 90 degrees while the EE is fixed in the base frame: in B_t the EE swings around
    T = 4
    base = np.zeros((T + 1, 3))
    base[:, 2] = np.linspace(0, np.pi / 2, T + 1)
    ee = np.tile([1.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0], (T + 1, 1))
    ep = Episode(state=np.zeros((T + 1, 2), np.float32), actions=np.zeros((T, 2), np.float32), ee_pose_base=ee,
                 base_pose=base, success=np.zeros(T, bool))
    traj = window_trajectories(ep, np.array([0]), T)[0]
    np.testing.assert_allclose(traj[-1, :3], [0.0, 1.0, 0.5], atol=1e-12)
    assert abs(abs(np.dot(traj[-1, 3:], quat_from_yaw(np.pi / 2))) - 1) < 1e-12


def test_expert_demos_recorded_past_success_run_until_the_script_ends(tmp_path):
    """A drawer counts as open mid-pull; --past-success keeps recording until the expert has let go and backed off."""
    from dt_gym.data.collect import collect_episodes
    from dt_gym.data.hdf5 import open_episodes

    kw = {"env_kwargs": {"obs_mode": "state"}, "seed": 3, "progress": False}
    cut = collect_episodes("dt_gym/ArxLift-OpenDrawer-v0", 1, tmp_path / "cut.h5", **kw)
    full = collect_episodes("dt_gym/ArxLift-OpenDrawer-v0", 1, tmp_path / "full.h5", past_success=True, **kw)
    a, b = open_episodes(cut.path, images=False)[0], open_episodes(full.path, images=False)[0]
    first = int(np.argmax(b.success))
    assert a.num_steps == first + 1 and b.num_steps > a.num_steps + 5  # same episode, continued after success
    np.testing.assert_array_equal(a.actions, b.actions[:a.num_steps])
    assert b.success[first:].all() and b.meta["past_success"] is True


def test_a_parallel_collect_records_the_same_episodes_in_seed_order_as_a_serial_one(tmp_path):
    import json

    from dt_gym.data.collect import collect_episodes
    from dt_gym.data.hdf5 import open_episodes

    kwargs = {"obs_mode": "state", "max_episode_steps": 12}
    for workers in (1, 2):  # 7 episodes through a window of 4 tasks at a time
        collect_episodes("dt_gym/ArxLift-CloseDrawer-v0", 7, tmp_path / f"w{workers}.h5", seed=5, env_kwargs=kwargs,
                         workers=workers, progress=False)
    serial, parallel = (open_episodes(tmp_path / f"w{w}.h5") for w in (1, 2))
    seeds = [e["episode_seed"] for e in json.loads((tmp_path / "w2.json").read_text())["episodes"]]
    assert seeds == list(range(5, 12)) and len(serial) == len(parallel) == 7
    for a, b in zip(serial, parallel):
        np.testing.assert_array_equal(a.actions, b.actions)
