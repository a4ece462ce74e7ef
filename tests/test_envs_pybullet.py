"""The PyBullet ARX LIFT envs: gymnasium API, spaces and info, determinism, save/restore replay, action
validation, the realism knobs and the base anti-windup."""

import subprocess
import sys
import warnings

import numpy as np
import pytest

pytest.importorskip("pybullet", reason="the ARX LIFT envs need pybullet")

import gymnasium as gym  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

import dt_gym  # noqa: E402,F401
from dt_gym.embodiment import ARX_ARM_JOINTS, ARX_LIFT  # noqa: E402
from dt_gym.envs.pybullet import PYBULLET_ENV_IDS, register_pybullet_envs  # noqa: E402
from dt_gym.envs.pybullet.env import ArxLiftEnv  # noqa: E402
from dt_gym.envs.pybullet.robot import RealismConfig  # noqa: E402
from dt_gym.geometry import integrate_planar_twist, quat_angle  # noqa: E402
from dt_gym.kinematics import RobotKinematics  # noqa: E402

ZERO = np.zeros(11, np.float32)


def scripted_actions(n: int, seed: int = 0) -> list[np.ndarray]:
    """Smooth whole-body actions that move base, lift, arm and gripper."""
    rng = np.random.default_rng(seed)
    out = []
    for t in range(n):
        a = np.zeros(11, np.float32)
        a[:3] = [0.6, -0.4, 0.5]
        a[3] = 0.5
        a[4:10] = 0.3 * np.sin(0.3 * t + np.arange(6))
        a[10] = 1.0 if t < n // 2 else -1.0
        out.append(np.clip(a + 0.05 * rng.standard_normal(11).astype(np.float32), -1, 1))
    return out


def test_import_registers_without_loading_pybullet():
    code = ("import sys, gymnasium, dt_gym, dt_gym.envs.pybullet as m; "
            "assert 'pybullet' not in sys.modules and 'pinocchio' not in sys.modules; "
            "print(sum(i in gymnasium.registry for i in m.PYBULLET_ENV_IDS))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "7"


def test_ids_registered_and_idempotent():
    assert len(PYBULLET_ENV_IDS) == 7
    for env_id in PYBULLET_ENV_IDS:
        assert env_id in gym.registry
        spec = gym.registry[env_id]
        assert isinstance(spec.entry_point, str) and spec.max_episode_steps > 0
        assert spec.kwargs == __import__("json").loads(__import__("json").dumps(spec.kwargs))  # JSON-only
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        register_pybullet_envs()
        dt_gym.register_envs()


@pytest.mark.parametrize("env_id", PYBULLET_ENV_IDS)
def test_check_env(env_id):
    env = gym.make(env_id, image_size=24, render_size=32)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # the checker must not even warn (e.g. about infinite bounds)
            check_env(env.unwrapped)
    finally:
        env.close()


def test_spaces_info_and_instruction():
    env = gym.make("dt_gym/ArxLift-PickPlaceApple-v0", image_size=32)
    obs, info = env.reset(seed=3)
    assert set(obs) == {"head_rgb", "wrist_rgb", "state"}
    assert obs["head_rgb"].shape == obs["wrist_rgb"].shape == (32, 32, 3) and obs["head_rgb"].dtype == np.uint8
    assert obs["state"].shape == (ARX_LIFT.state_dim,) and obs["state"].dtype == np.float32
    assert info["instruction"] == env.unwrapped.instruction == "put the apple in the bowl"
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(scripted_actions(1)[0])
    assert env.observation_space.contains(obs)
    assert info["ee_pose_base"].shape == (7,) and info["base_pose"].shape == (3,)
    assert info["base_pose_true"].shape == (3,)
    assert info["task"] == "pick_place" and info["fruit"] == "apple"
    for key in ("is_success", "grasped", "robot_collision"):
        assert isinstance(info[key], bool)
    assert reward == 0.0 and not terminated
    # state layout: EE pose in the base frame, and the twist from the odometry filter
    np.testing.assert_allclose(obs["state"][list(ARX_LIFT.ee_state)], info["ee_pose_base"], atol=1e-6)
    np.testing.assert_allclose(obs["state"][15:18], env.unwrapped.robot.base_twist_estimate, atol=1e-6)
    # the odometry estimate is close to, but not equal to, the ground truth
    assert 0 < np.linalg.norm(info["base_pose"][:2] - info["base_pose_true"][:2]) < 0.02
    env.close()
    drawer = gym.make("dt_gym/ArxLift-CloseDrawer-v0", obs_mode="state")
    obs, info = drawer.reset(seed=0)
    assert set(obs) == {"state"} and info["instruction"] == "close the drawer"
    assert 0.18 <= info["drawer_opening"] <= 0.30 and info["task"] == "close_drawer"
    drawer.close()


def test_ee_pose_base_equals_pinocchio_fk():
    env = ArxLiftEnv(task="open_drawer", obs_mode="state")
    env.reset(seed=1)
    kin = RobotKinematics(ARX_LIFT.urdf_path(), ("lift", *ARX_ARM_JOINTS), ARX_LIFT.ee_frame)
    for a in scripted_actions(8):
        info = env.step_physics(a)
        q = info["state"][:7].astype(np.float64)
        q_exact = env.unwrapped.robot.joint_states()[0]
        fk = kin.fk(q_exact)
        np.testing.assert_allclose(fk[:3], info["ee_pose_base"][:3], atol=1e-6)
        assert quat_angle(fk[3:], info["ee_pose_base"][3:]) < 1e-5
        np.testing.assert_allclose(q, q_exact, atol=1e-6)
    env.close()


def test_same_seed_bit_identical_and_different_seeds_differ():
    env = ArxLiftEnv(task="pick_place", image_size=32)
    acts = scripted_actions(4)

    def rollout(seed):
        obs, info = env.reset(seed=seed)
        out = [obs]
        for a in acts:
            out.append(env.step(a)[0])
        return out, info, env.unwrapped.task.fruit_position(), env.unwrapped.task.bowl_position.copy()

    a, info_a, fruit_a, bowl_a = rollout(7)
    b, info_b, fruit_b, bowl_b = rollout(7)
    for oa, ob in zip(a, b):
        for key in oa:
            np.testing.assert_array_equal(oa[key], ob[key])
    np.testing.assert_array_equal(info_a["base_pose"], info_b["base_pose"])
    c, info_c, fruit_c, bowl_c = rollout(8)
    assert not np.allclose(fruit_a, fruit_c) and not np.allclose(bowl_a, bowl_c)
    assert not np.allclose(info_a["base_pose_true"], info_c["base_pose_true"])
    env.close()
    d1, d2 = ArxLiftEnv(task="open_drawer", obs_mode="state"), ArxLiftEnv(task="open_drawer", obs_mode="state")
    d1.reset(seed=0)
    d2.reset(seed=1)
    assert not np.allclose(d1.task.cabinet.handle_pose(), d2.task.cabinet.handle_pose())
    assert d1.task.cabinet.friction_force != d2.task.cabinet.friction_force
    d1.close()
    d2.close()


def test_save_restore_replay_is_bit_identical():
    env = ArxLiftEnv(task="close_drawer", image_size=32)
    env.reset(seed=5)
    acts = scripted_actions(10, seed=1)
    for a in acts[:3]:
        env.step(a)
    snap = env.save_state()
    first = [env.step(a) for a in acts[3:]]
    env.restore_state(snap)
    assert env.elapsed_steps == 3
    second = [env.step(a) for a in acts[3:]]
    for (o1, r1, t1, _, i1), (o2, r2, t2, _, i2) in zip(first, second):
        for key in o1:
            np.testing.assert_array_equal(o1[key], o2[key])
        for key in ("ee_pose_base", "base_pose", "base_pose_true"):
            np.testing.assert_array_equal(i1[key], i2[key])
        assert i1["drawer_opening"] == i2["drawer_opening"] and r1 == r2 and t1 == t2
    # step_physics advances exactly like step, without rendering
    env.restore_state(snap)
    infos = [env.step_physics(a) for a in acts[3:]]
    np.testing.assert_array_equal(infos[-1]["state"], second[-1][0]["state"])
    env.reset(seed=5)
    with pytest.raises(ValueError, match="earlier world"):
        env.restore_state(snap)
    env.close()


@pytest.mark.parametrize(
    "action, message",
    [
        (np.zeros(10), r"shape \(11,\)"),
        (np.zeros((1, 11)), r"shape \(11,\)"),
        (np.array([np.nan] + [0.0] * 10), r"NaN or inf in channels \['vx'\]"),
        (np.array([0.0] * 10 + [np.inf]), r"NaN or inf in channels \['grip'\]"),
        (np.array([0.0, 1.01] + [0.0] * 9), r"out of bounds .*'vy'"),
        ("forward", "numeric array"),
    ],
)
def test_bad_actions_raise(action, message):
    env = ArxLiftEnv(task="open_drawer", obs_mode="state")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(action)
    env.step(np.full(11, 1.0 + 5e-7))  # within the 1e-6 tolerance: accepted
    env.close()


def test_bad_kwargs_raise():
    with pytest.raises(ValueError, match="unknown task"):
        ArxLiftEnv(task="stack")
    with pytest.raises(ValueError, match="only applies"):
        ArxLiftEnv(task="open_drawer", fruit="apple")
    with pytest.raises(ValueError, match="unknown fruit"):
        ArxLiftEnv(task="pick_place", fruit="banana")
    with pytest.raises(ValueError, match="unknown keys"):
        ArxLiftEnv(task="pick_place", realism={"base_lag": 0.1})
    with pytest.raises(ValueError, match="image_size"):
        ArxLiftEnv(task="pick_place", image_size=4)
    with pytest.raises(ValueError, match="wheel_slip"):
        RealismConfig(wheel_slip=-0.1)


def test_render_rgb_array():
    env = gym.make("dt_gym/ArxLift-OpenDrawer-v0", obs_mode="state", render_mode="rgb_array", render_size=64)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8 and frame.std() > 5
    assert ArxLiftEnv.metadata == {"render_modes": ["rgb_array"], "render_fps": 10}
    env.close()
    env.close()  # idempotent


def _open_loop_error(realism) -> float:
    """Mean EE world-position error of an open-loop prediction (integrate the commands + FK) over 16 steps."""
    env = ArxLiftEnv(task="pick_place", obs_mode="state", realism=realism)
    env.reset(seed=2)
    robot = env.robot
    kin = RobotKinematics(ARX_LIFT.urdf_path(), ("base_x", "base_y", "base_yaw", "lift", *ARX_ARM_JOINTS),
                          ARX_LIFT.ee_frame)
    acts = scripted_actions(16, seed=3)
    phys = ARX_LIFT.denormalize(np.array(acts))
    base = integrate_planar_twist(robot.base_pose_true(), phys[:, :3], ARX_LIFT.control_dt, 24)
    lift = robot.lift_target + np.cumsum(phys[:, 3])
    arm = robot.arm_target + np.cumsum(phys[:, 4:10], axis=0)
    errs = []
    for k, a in enumerate(acts):
        env.step_physics(a)
        pred = kin.fk(np.concatenate([base[k], [lift[k]], arm[k]]))
        errs.append(np.linalg.norm(pred[:3] - robot.ee_pose_world()[:3]))
    env.close()
    return float(np.mean(errs))


def test_realism_knobs_default_on_and_break_open_loop_prediction():
    assert ArxLiftEnv(task="pick_place", obs_mode="state").realism == RealismConfig()
    assert RealismConfig().base_tau > 0 and RealismConfig().wheel_slip > 0 and RealismConfig().arm_gain < 0.3
    ideal, real = _open_loop_error("off"), _open_loop_error(None)
    assert ideal < 0.003  # stiff actuation: the analytic rollout is nearly exact
    assert real > 0.01 and real > 5 * ideal  # lag + slip + soft arm: it is not


def test_blocked_base_does_not_wind_up():
    """Driving into the table: the base stops, the collision is flagged and the integrated command stays
    within the anti-windup lead of the measured pose."""
    env = ArxLiftEnv(task="pick_place", obs_mode="state")
    env.reset(seed=0)
    robot = env.robot
    a = np.zeros(11, np.float32)
    a[0] = 1.0
    collided = False
    for _ in range(60):
        info = env.step_physics(a)
        collided = collided or info["robot_collision"]
        lead = robot.base_command - robot.base_pose_true()
        assert np.hypot(lead[0], lead[1]) <= robot.MAX_LEAD_XY + 1e-3  # + the motion of the last sub-step
    assert collided
    x_blocked = robot.base_pose_true()[0]
    # the table edge is at about x = 0.75; the chassis front (0.25 m ahead of the base) stops at the legs
    assert x_blocked < 0.75
    for _ in range(5):  # once the command stops, the base does not jump ahead
        env.step_physics(ZERO)
    assert robot.base_pose_true()[0] < x_blocked + 0.03
    env.close()


@pytest.mark.parametrize("env_id, kwargs", [("dt_gym/ArxLift-OpenDrawer-v0", {"obs_mode": "state"}),
                                            ("dt_gym/ArxLift-PickPlace-v0", {"image_size": 16})])
def test_an_env_dropped_without_close_frees_its_physics_server_at_once(env_id, kwargs):
    """No reference cycle keeps the env (and its PyBullet server) alive until the cyclic GC runs: 20 dropped envs
    used to hold 20 servers and +330 MB."""
    import gc
    import weakref

    import pybullet

    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    env.step(ZERO)
    snapshot = env.unwrapped.save_state()
    env.unwrapped.restore_state(snapshot)
    client = env.unwrapped.sim.p._client
    alive = weakref.ref(env.unwrapped)
    assert pybullet.isConnected(physicsClientId=client)
    gc.collect()
    gc.disable()  # refcounting only
    try:
        del env, snapshot
        assert alive() is None
        assert not pybullet.isConnected(physicsClientId=client)
    finally:
        gc.enable()


def test_close_is_idempotent_and_the_env_reopens_on_reset():
    env = gym.make("dt_gym/ArxLift-CloseDrawer-v0", obs_mode="state")
    env.reset(seed=1)
    env.close()
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.unwrapped.step_physics(ZERO)
    env.reset(seed=1)
    env.step(ZERO)
    env.close()
