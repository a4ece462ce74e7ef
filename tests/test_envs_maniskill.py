"""The twelve ManiSkill ids: registration, and the synthetic Fetch set-table envs on real ManiSkill / SAPIEN.

Envs are made once per module (state mode where images are not needed); every sim test skips with the reason
when SAPIEN cannot create a render device (ManiSkill needs one even for state observations).
"""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import dt_gym
from dt_gym.embodiment import FETCH, FETCH_ARM_JOINTS
from dt_gym.envs.maniskill import FETCH_SET_TABLE_ENV_IDS, MANISKILL_ENV_IDS, MSHAB_ENV_IDS
from dt_gym.envs.maniskill.device import render_device_unavailable
from dt_gym.envs.maniskill.tasks import FETCH_REST_QPOS, SUBTASKS, get_subtask, success_components

needs_sim = pytest.mark.skipif(render_device_unavailable() is not None, reason=str(render_device_unavailable()))
pytestmark = [pytest.mark.maniskill, pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning")]


# ---------------------------------------------------------------------------------------------- no simulator
def test_twelve_set_table_ids_and_two_pick_cube_ids_registered_with_json_kwargs():
    from dt_gym.envs.maniskill.registration import PICK_CUBE_ENV_IDS

    assert len(MANISKILL_ENV_IDS) == 14 and set(MANISKILL_ENV_IDS) <= set(dt_gym.ENV_IDS)
    assert sorted(PICK_CUBE_ENV_IDS) == ["dt_gym/PickCube-EEDelta-v0", "dt_gym/PickCube-JointDelta-v0"]
    for task in ("PickApple", "PickBowl", "OpenFridge", "CloseFridge", "OpenDrawer", "CloseDrawer"):
        for fam in ("MSHAB-SetTable", "FetchSetTable"):
            spec = gym.spec(f"dt_gym/{fam}-{task}-v0")
            assert isinstance(spec.entry_point, str) and spec.max_episode_steps == 200
            assert set(spec.kwargs) == {"subtask"} and spec.kwargs["subtask"] in SUBTASKS


def test_import_dt_gym_loads_no_simulator():
    code = "import sys, dt_gym; print([m for m in ('mani_skill', 'sapien', 'torch') if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_unknown_subtask_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown set_table subtask 'pick_pear'"):
        get_subtask("pick_pear")


def _components(name, joint=0.0, tcp_off=0.0, qpos_off=0.0, qvel=0.0, force=0.0, steps=10, grasped=False):
    st = SUBTASKS[name]
    q = torch.tensor([FETCH_REST_QPOS]) + qpos_off
    return success_components(
        st, tcp_pos_world=torch.tensor([[0.5 + tcp_off, 0.0, 1.25]]), ee_rest_world=torch.tensor([[0.5, 0.0, 1.25]]),
        robot_qpos=q, robot_qvel=torch.full((1, 15), qvel), is_grasped=torch.tensor([grasped]),
        joint_value=torch.tensor([joint]), joint_limits=torch.tensor([[0.0, 1.0]]),
        cumulative_force=torch.tensor([force]), elapsed_steps=torch.tensor([steps]))


def test_mshab_success_rule_components():
    assert _components("open_drawer", joint=0.95)["success"].item()
    assert not _components("open_drawer", joint=0.85)["success"].item()  # drawer: 90% of the range
    assert _components("open_fridge", joint=0.8)["success"].item()  # fridge: 75%
    assert not _components("open_fridge", joint=0.7)["articulation_open"].item()
    assert _components("close_drawer", joint=0.005)["success"].item()
    assert not _components("close_fridge", joint=0.02)["success"].item()  # closed: below 1% of the range
    assert not _components("close_drawer", tcp_off=0.06)["ee_rest"].item()  # 5 cm carry-point tolerance
    assert not _components("close_drawer", qvel=-0.3)["is_static"].item()  # |v|, not signed v
    assert not _components("close_drawer", qpos_off=0.3)["robot_rest"].item()  # 0.2 rad without an object
    assert not _components("close_drawer", force=10001.0)["success"].item()
    assert _components("close_drawer", force=10001.0)["fail"].item()
    assert _components("pick_apple", grasped=True, qpos_off=0.5)["success"].item()  # 0.6 rad while holding
    assert not _components("pick_bowl", grasped=True, force=5001.0)["success"].item()  # pick: 5000 N
    assert not _components("pick_apple", grasped=False)["success"].item()
    assert _components("pick_apple", grasped=False, steps=200)["fail"].item()


def test_spawn_is_seeded_and_collision_free():
    pytest.importorskip("mani_skill")
    from dt_gym.envs.maniskill.scene import SetTableLayout
    from dt_gym.envs.maniskill.spawn import SpawnConfig, base_clearance, sample_episode

    lay, spawn = SetTableLayout(), SpawnConfig()
    for name, st in SUBTASKS.items():
        a = sample_episode(st, lay, spawn, np.random.RandomState(5))
        assert a == sample_episode(st, lay, spawn, np.random.RandomState(5))
        assert a != sample_episode(st, lay, spawn, np.random.RandomState(6))
        assert base_clearance(lay, a.robot_xy, a.drawer, a.door) >= spawn.clearance
        lo, hi = st.init_opening
        drawer = st.articulation == "kitchen_counter"
        joint, top = (a.drawer, lay.drawer_travel) if drawer else (a.door, lay.door_max_angle)
        assert lo * top - 1e-9 <= joint <= hi * top + 1e-9, name
    with pytest.raises(RuntimeError, match="no collision-free robot spawn"):
        sample_episode(SUBTASKS["open_drawer"], lay, SpawnConfig(clearance=5.0, max_tries=20), np.random.RandomState(0))
    with pytest.raises(ValueError, match="SetTableLayout.wall"):
        SetTableLayout(wall=-0.1)


# ---------------------------------------------------------------------------------------------- on the simulator
@pytest.fixture(scope="module")
def drawer_env():
    env = gym.make("dt_gym/FetchSetTable-OpenDrawer-v0", obs_mode="state")
    yield env
    env.close()


@needs_sim
def test_fetch_ids_pass_check_env():
    for env_id in FETCH_SET_TABLE_ENV_IDS:
        env = gym.make(env_id, obs_mode="state")
        check_env(env.unwrapped, skip_render_check=True)
        env.close()


@needs_sim
def test_rgb_observations_and_render():
    env = gym.make("dt_gym/FetchSetTable-PickBowl-v0", image_size=64, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=1)
    assert set(obs) == {"head_rgb", "wrist_rgb", "state"}
    for key in ("head_rgb", "wrist_rgb"):
        assert obs[key].shape == (64, 64, 3) and obs[key].dtype == np.uint8 and obs[key].std() > 1.0
    assert not np.array_equal(obs["head_rgb"], obs["wrist_rgb"])
    frame = env.render()
    assert frame.shape == (384, 384, 3) and frame.dtype == np.uint8 and frame.std() > 1.0
    env.close()


@needs_sim
def test_spaces_info_and_instruction(drawer_env):
    env = drawer_env
    assert env.observation_space["state"].shape == (42,) and set(env.observation_space) == {"state"}
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (13,), np.float32)
    obs, info = env.reset(seed=0)
    assert obs["state"].dtype == np.float32 and np.all(np.isfinite(obs["state"]))
    assert info["instruction"] == env.unwrapped.instruction == "Open the drawer." and info["task"] == "open_drawer"
    obs, r, term, trunc, info = env.step(np.zeros(13, np.float32))
    assert info["ee_pose_base"].shape == (7,) and info["base_pose"].shape == (3,)
    for k in ("is_success", "success", "fail", "is_grasped", "ee_rest", "robot_rest", "is_static",
              "cumulative_force_within_limit", "articulation_open"):
        assert isinstance(info[k], bool), k
    np.testing.assert_allclose(info["ee_pose_base"], obs["state"][24:31], atol=1e-6)
    assert obs["state"][41] == float(info["is_grasped"])


@needs_sim
def test_bad_actions_raise(drawer_env):
    env = drawer_env.unwrapped
    env.reset(seed=0)
    for bad, match in ((np.zeros(12, np.float32), "shape"), (np.full(13, np.nan, np.float32), "NaN"),
                       (np.full(13, 1.5, np.float32), "outside"), (np.array(["a"] * 13), "numeric")):
        with pytest.raises(ValueError, match=match):
            env.step(bad)


@needs_sim
def test_same_seed_same_observations(drawer_env):
    env = drawer_env
    a, _ = env.reset(seed=11)
    b, _ = env.reset(seed=11)
    c, _ = env.reset(seed=12)
    np.testing.assert_array_equal(a["state"], b["state"])
    assert not np.array_equal(a["state"], c["state"])


@needs_sim
def test_restore_state_replays_bit_identically(drawer_env):
    env = drawer_env.unwrapped
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (12, 13)).astype(np.float32)
    for a in actions[:4]:
        env.step(a)
    saved = env.save_state()
    first = [env.step(a)[0]["state"] for a in actions]
    env.restore_state(saved)
    second = [env.step(a)[0]["state"] for a in actions]
    np.testing.assert_array_equal(np.stack(first), np.stack(second))
    env.restore_state(saved)  # the cheap, non-rendering step follows the same physics
    third = [env.step_state(a)[0] for a in actions]
    np.testing.assert_array_equal(np.stack(first), np.stack(third))
    with pytest.raises(ValueError, match="save_state"):
        env.restore_state({"bogus": 1})


@needs_sim
def test_ee_pose_matches_pinocchio_fk(drawer_env):
    from dt_gym.kinematics import RobotKinematics

    env = drawer_env.unwrapped
    obs, info = env.reset(seed=4)
    rng = np.random.default_rng(1)
    for _ in range(6):
        a = np.zeros(13, np.float32)
        a[:7] = rng.uniform(-1, 1, 7)
        obs, _, _, _, info = env.step(a)
    kin = RobotKinematics(FETCH.urdf_path(), ("torso_lift_joint",) + FETCH_ARM_JOINTS, FETCH.ee_frame)
    qpos = obs["state"][:12]  # torso, head pan, shoulder pan, head tilt, shoulder lift, upperarm, elbow, ...
    q = np.concatenate([[qpos[0]], qpos[[2, 4, 5, 6, 7, 8, 9]]])
    fk = kin.fk(q)
    np.testing.assert_allclose(fk[:3], info["ee_pose_base"][:3], atol=2e-3)
    assert abs(abs(np.dot(fk[3:], info["ee_pose_base"][3:])) - 1.0) < 1e-4


@needs_sim
def test_base_odometry_follows_the_unicycle_commands(drawer_env):
    from dt_gym.geometry import integrate_planar_twist, se2_compose, se2_inverse

    env = drawer_env.unwrapped
    _, info = env.reset(seed=5)
    start = info["base_pose"]
    actions = np.zeros((30, 13), np.float32)
    actions[:, 11] = 0.3  # 0.3 m/s forward
    actions[15:, 12] = 0.2  # then also turn left at 0.63 rad/s
    for a in actions:
        _, _, _, _, info = env.step(a)
    moved = se2_compose(se2_inverse(start), info["base_pose"])
    pred = integrate_planar_twist(np.zeros(3), FETCH.body_twist(actions), FETCH.control_dt)[-1]
    assert moved[0] > 0.3 and moved[2] > 0.3  # it drove forward and turned left
    np.testing.assert_allclose(moved, pred, atol=0.06)  # the base lags its command a little


@needs_sim
def test_success_rule_fires_in_the_sim(drawer_env):
    env = drawer_env.unwrapped
    env.reset(seed=6)
    sb = env.sim_env.scene_builder
    sb.set_articulation_state(sb.counter, 0.39)  # drawer 97.5% open, robot at rest and still
    _, _, terminated, _, info = env.step(np.zeros(13, np.float32))
    assert info["articulation_open"] and info["ee_rest"] and info["robot_rest"] and info["is_static"]
    assert info["is_success"] and terminated
    env.reset(seed=6)
    a = np.zeros(13, np.float32)
    a[0] = 1.0  # the arm moves: not at rest, not static
    _, _, terminated, _, info = env.step(a)
    assert not info["is_success"] and not terminated


def test_mshab_ids_listed():
    assert len(MSHAB_ENV_IDS) == 6 and all(i.startswith("dt_gym/MSHAB-SetTable-") for i in MSHAB_ENV_IDS)


@needs_sim
@pytest.mark.parametrize("env_id", ["dt_gym/PickCube-JointDelta-v0", "dt_gym/PickCube-EEDelta-v0"])
def test_pick_cube_ids_pass_check_env_and_replay_from_a_saved_state(env_id):
    """Through ForeignEnvAdapter: Gymnasium's checker (the reset seed reaches env.np_random, unseeded resets are
    reproducible after a seeded one) and save_state / restore_state (the oracle and candidate labels need it)."""
    import warnings

    env = gym.make(env_id, obs_mode="state")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the adapter's state Box is unbounded: a warning, not a failure
        check_env(env, skip_render_check=True)
    env.reset(seed=3)
    adapter = env.env.env.env  # TimeLimit > OrderEnforcing > PassiveEnvChecker > ForeignEnvAdapter
    assert type(adapter).__name__ == "ForeignEnvAdapter"
    state = adapter.save_state()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (5, env.action_space.shape[0])).astype(np.float32)
    first = [env.step(a)[0]["state"] for a in actions]
    adapter.restore_state(state)
    again = [env.step(a)[0]["state"] for a in actions]
    np.testing.assert_array_equal(np.stack(first), np.stack(again))
    assert not np.array_equal(first[0], first[-1])
    env.close()
