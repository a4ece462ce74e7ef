"""The analytical open-loop FK baseline on the ARX LIFT analogue (checked against PyBullet) and on Fetch
(ManiSkill's URDF; the live-simulator check needs mani_skill and a Vulkan device)."""

import importlib.util
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from dt_gym import geometry as G
from dt_gym.embodiment import ARX_LIFT, FETCH
from dt_gym.models.world_models.fk import AnalyticalFKConfig, AnalyticalFKModel

H = 16
PROTOTYPE_URDF = Path("/work/shared/prototypes/pybullet_arx_lift/arx_lift.urdf")


@pytest.fixture(scope="module")
def arx(tmp_path_factory):
    """ARX embodiment with a URDF that exists: the packaged asset, else the scoping prototype copied to tmp."""
    try:
        ARX_LIFT.urdf_path()
        return ARX_LIFT
    except FileNotFoundError:
        if not PROTOTYPE_URDF.is_file():
            pytest.skip("no ARX LIFT URDF: dt_gym/assets/arx_lift/arx_lift.urdf is not written yet")
        dst = tmp_path_factory.mktemp("urdf") / "arx_lift.urdf"
        shutil.copy(PROTOTYPE_URDF, dst)
        return ARX_LIFT.replace(urdf=str(dst))


@pytest.fixture(scope="module")
def arx_model(arx):
    return AnalyticalFKModel(embodiment=arx)


def pybullet_ee_in_base(urdf: Path, joints: dict[str, float]) -> np.ndarray:
    """Independent reference: ee_link in base_link from PyBullet's own forward kinematics (link frames)."""
    import pybullet as p

    cid = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(str(urdf), useFixedBase=True, physicsClientId=cid)
        index = {p.getJointInfo(robot, i, physicsClientId=cid)[1].decode(): i
                 for i in range(p.getNumJoints(robot, physicsClientId=cid))}
        for name, value in joints.items():
            p.resetJointState(robot, index[name], value, physicsClientId=cid)

        def link(joint):
            s = p.getLinkState(robot, index[joint], computeForwardKinematics=True, physicsClientId=cid)
            return np.concatenate([s[4], G.quat_from_xyzw(s[5])])  # URDF link frame, not the COM frame

        return G.pose_compose(G.pose_inverse(link("base_yaw")), link("ee_joint"))
    finally:
        p.disconnect(cid)


def arx_states(model, n, seed=0):
    """Random in-limit ARX states whose EE entries come from PyBullet (so they are measured, not FK output)."""
    rng = np.random.default_rng(seed)
    lo, hi = model.kin.lower[:7], model.kin.upper[:7]
    q = rng.uniform(lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo), (n, 7))
    state = np.zeros((n, ARX_LIFT.state_dim), np.float32)
    state[:, :7] = q
    fixed = dict(ARX_LIFT.fixed_joints)
    for b in range(n):
        joints = dict(zip(model.joints[:7], q[b]), **fixed)
        state[b, 18:25] = pybullet_ee_in_base(model.embodiment.urdf_path(), joints)
    return state


def assert_poses_close(a, b, pos_tol=1e-5, rot_tol=1e-5):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    assert np.abs(a[..., :3] - b[..., :3]).max() < pos_tol
    assert G.quat_angle(G.quat_normalize(a[..., 3:]), G.quat_normalize(b[..., 3:])).max() < rot_tol


def test_fk_of_the_current_state_reproduces_the_measured_ee_pose(arx_model):
    state = arx_states(arx_model, 6)
    assert_poses_close(arx_model.ee_from_state(state), state[:, 18:25])


def test_zero_chunk_predicts_the_current_pose_everywhere(arx_model):
    state = arx_states(arx_model, 3, seed=1)
    out = arx_model.predict({"state": state}, np.zeros((3, 4, H, ARX_LIFT.action_dim)))
    assert out.shape == (3, 4, H, 7) and out.dtype == torch.float32
    assert_poses_close(out.numpy(), np.broadcast_to(state[:, None, None, 18:25], out.shape))


@pytest.mark.parametrize("axis", [0, 1])
def test_pure_base_translation_moves_the_ee_by_v_times_t(arx_model, axis):
    state = arx_states(arx_model, 2, seed=2)
    a = np.zeros((2, 1, H, ARX_LIFT.action_dim))
    a[..., axis] = 0.5  # 0.5 * 0.2 m/s = 0.1 m/s along x (axis 0) or y (axis 1) of B_t
    out = arx_model.rollout(arx_model.encode({"state": state}), a).numpy()[:, 0]
    t = ARX_LIFT.control_dt * np.arange(1, H + 1)  # waypoint h is after action h: (h + 1) control periods
    expected = np.repeat(state[:, None, 18:25].astype(np.float64), H, axis=1)
    expected[..., axis] += 0.1 * t
    assert_poses_close(out, expected)


def test_pure_yaw_rotates_the_ee_about_the_base(arx_model):
    state = arx_states(arx_model, 2, seed=3)
    a = np.zeros((2, 1, H, ARX_LIFT.action_dim))
    a[..., 2] = 1.0  # 0.45 rad/s
    out = arx_model.rollout(arx_model.encode({"state": state}), a).numpy()[:, 0]
    yaw = 0.45 * ARX_LIFT.control_dt * np.arange(1, H + 1)
    expected = G.pose_compose(G.se2_to_pose(np.stack([0 * yaw, 0 * yaw, yaw], -1))[None], state[:, None, 18:25])
    assert_poses_close(out, expected)


def test_joint_deltas_accumulate_and_clip_at_urdf_limits(arx_model):
    state = arx_states(arx_model, 1, seed=4)
    state[0, 0] = 0.36  # lift, limit 0.38
    a = np.zeros((1, 1, H, ARX_LIFT.action_dim))
    a[..., 3] = 1.0  # +0.01 m per step: reaches the limit after two steps, then stays clipped
    a[..., 4] = 0.5  # joint1 +0.06 rad per step
    out = arx_model.rollout(arx_model.encode({"state": state}), a).numpy()[0, 0]
    q = np.repeat(np.concatenate([state[0, :7], [0.022, 0.022]])[None], H, 0).astype(np.float64)
    q[:, 0] = np.minimum(0.36 + 0.01 * np.arange(1, H + 1), 0.38)
    q[:, 1] = np.minimum(state[0, 1] + 0.06 * np.arange(1, H + 1), arx_model.kin.upper[1])
    assert_poses_close(out, arx_model.ee_in_base(q))
    assert not np.allclose(out[1], out[2])  # joint1 keeps moving after the lift stopped


def test_batched_rollout_equals_candidate_loop(arx_model):
    state = arx_states(arx_model, 2, seed=5)
    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, (2, 5, H, ARX_LIFT.action_dim))
    ctx = arx_model.encode({"state": state})
    batched = arx_model.rollout(ctx, a)
    looped = torch.cat([arx_model.rollout(ctx, a[:, n:n + 1]) for n in range(5)], dim=1)
    torch.testing.assert_close(batched, looped, atol=0, rtol=0)
    assert arx_model.num_parameters() == 0


def test_bad_inputs_and_config(arx, arx_model):
    state = arx_states(arx_model, 2, seed=6)
    ctx = arx_model.encode({"state": state})
    with pytest.raises(ValueError, match=r"actions must be \(B, N, 16, 11\).*got \(2, 3, 16, 13\)"):
        arx_model.rollout(ctx, np.zeros((2, 3, H, 13)))
    with pytest.raises(ValueError, match=r"at least one candidate"):
        arx_model.rollout(ctx, np.zeros((2, 0, H, 11)))
    bad = state.copy()
    bad[0, 2] = np.nan
    with pytest.raises(ValueError, match="state contains NaN or inf"):
        arx_model.encode({"state": bad})
    with pytest.raises(ValueError, match=r"state must be \(B, 25\)"):
        arx_model.encode({"state": state[:, :20]})
    with pytest.raises(ValueError, match="moves with the joints"):
        AnalyticalFKModel(AnalyticalFKConfig(base_frame="link2"), embodiment=arx)
    with pytest.raises(KeyError, match="frame 'chassis' not in the URDF"):
        AnalyticalFKModel(AnalyticalFKConfig(base_frame="chassis"), embodiment=arx)
    with pytest.raises(ValueError, match="base_integration"):
        AnalyticalFKConfig(base_integration="rk4")
    with pytest.raises(FileNotFoundError, match="URDF not found"):
        AnalyticalFKModel(embodiment=ARX_LIFT.replace(urdf="/nonexistent/arx.urdf"))


# ---------------------------------------------------------------------------------------------- Fetch
needs_mani_skill = pytest.mark.skipif(importlib.util.find_spec("mani_skill") is None,
                                      reason="mani_skill is not installed (pip install 'dt-gym[maniskill]')")


@pytest.fixture(scope="module")
def fetch_model():
    return AnalyticalFKModel(AnalyticalFKConfig(embodiment="fetch_mshab"))


def fetch_state(model, seed=0):
    rng = np.random.default_rng(seed)
    state = np.zeros((1, FETCH.state_dim), np.float32)
    lo = np.where(np.isfinite(model.kin.lower), model.kin.lower, -np.pi)[:12]
    hi = np.where(np.isfinite(model.kin.upper), model.kin.upper, np.pi)[:12]
    state[0, :12] = rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo))
    state[0, 24:31] = model.ee_from_state(state)[0]
    return state


@needs_mani_skill
def test_fetch_unicycle_forward_and_continuous_joints(fetch_model):
    state = fetch_state(fetch_model)
    a = np.zeros((1, 2, H, FETCH.action_dim))
    a[:, 0, :, 11] = 1.0  # base_v: 1 m/s forward
    a[:, 1, :, 4] = 1.0  # forearm_roll (continuous) +0.1 rad per step, no limit
    a[:, 1, :, 7] = 1.0  # gripper is absolute, not a joint delta: no effect on gripper_link
    out = fetch_model.rollout(fetch_model.encode({"state": state}), a).numpy()[0]
    expected = np.repeat(state[:, 24:31].astype(np.float64), H, 0)
    expected[:, 0] += 1.0 * FETCH.control_dt * np.arange(1, H + 1)
    assert_poses_close(out[0], expected)
    q = np.repeat(fetch_model.encode({"state": state}).joints, H, 0)
    q[:, fetch_model.joints.index("forearm_roll_joint")] += 0.1 * np.arange(1, H + 1)
    assert_poses_close(out[1], fetch_model.ee_in_base(q))


def _maniskill_fetch_env():
    try:
        import gymnasium as gym
        import mani_skill.envs  # noqa: F401  (registers the ManiSkill ids)

        return gym.make("PickCube-v1", robot_uids="fetch", obs_mode="state_dict", control_mode="pd_joint_delta_pos",
                        num_envs=1, sim_backend="cpu", render_backend="cpu")
    except Exception as e:  # no Vulkan device, missing assets, ...: this is an optional stack
        pytest.skip(f"ManiSkill Fetch env unavailable: {type(e).__name__}: {e}")


@needs_mani_skill
@pytest.mark.maniskill
def test_fetch_fk_matches_maniskill_tcp_pose(fetch_model):
    env = _maniskill_fetch_env()
    try:
        env.reset(seed=0)
        agent = env.unwrapped.agent
        rng = np.random.default_rng(1)
        for _ in range(3):
            qpos = agent.robot.get_qpos().clone()
            qpos[0, 5:13] += torch.as_tensor(rng.uniform(-0.4, 0.4, 8), dtype=qpos.dtype)  # arm and head
            agent.robot.set_qpos(qpos)
            state = np.zeros((1, FETCH.state_dim), np.float32)
            state[0, :12] = qpos[0, 3:].numpy()  # MS-HAB drops the three virtual base joints
            tcp = (agent.base_link.pose.inv() * agent.tcp.pose).raw_pose.numpy()
            assert_poses_close(fetch_model.ee_from_state(state), tcp, pos_tol=1e-4, rot_tol=1e-4)
    finally:
        env.close()


def _fixed_arm(**layout):
    """The ARX analogue's arm as a fixed-base robot with another action layout (same URDF)."""
    from dt_gym.embodiment import ARX_ARM_JOINTS, Embodiment

    joints = ("lift", *ARX_ARM_JOINTS)
    base = dict(name="fixed_arm", action_names=tuple(f"c{i}" for i in range(8)), action_scale=(1.0,) * 8,
                action_offset=(0.0,) * 8, base_model="fixed", base_action=(), joint_delta_action=(),
                state_names=(*joints, "x", "y", "z", "qw", "qx", "qy", "qz"),
                joint_state=tuple((j, i) for i, j in enumerate(joints)), ee_state=tuple(range(7, 14)), control_dt=0.1,
                base_substeps=1, urdf=ARX_LIFT.urdf, ee_frame=ARX_LIFT.ee_frame, fixed_joints=ARX_LIFT.fixed_joints,
                image_keys=("cam",))
    return Embodiment(**{**base, **layout})


def test_absolute_joint_targets_and_ee_deltas_have_an_intent_model():
    from dt_gym.embodiment import ARX_ARM_JOINTS

    joints = ("lift", *ARX_ARM_JOINTS)
    targets = _fixed_arm(joint_target_action=tuple((j, i) for i, j in enumerate(joints)), gripper_action=(7,))
    fk = AnalyticalFKModel(AnalyticalFKConfig(embodiment="fixed_arm", horizon=4), targets)
    q = np.array([0.2, 0.1, 1.8, 1.4, -0.3, 0.2, 0.1])
    state = np.concatenate([q, np.zeros(7)])[None]
    state[:, 7:] = fk.ee_from_state(torch.as_tensor(state))
    chunk = np.zeros((1, 1, 4, 8))
    chunk[..., :7] = q  # hold the joints where they are: the planned EE stays put
    traj = fk.predict({"state": torch.as_tensor(state)}, torch.as_tensor(chunk))[0, 0].numpy()
    np.testing.assert_allclose(traj, np.repeat(state[:, 7:], 4, 0), atol=1e-6)
    ee = _fixed_arm(ee_delta_action=tuple(range(6)), gripper_action=(6,))
    fk = AnalyticalFKModel(AnalyticalFKConfig(embodiment="fixed_arm", horizon=3), ee)
    start = np.array([0.4, 0.0, 0.6, 1.0, 0.0, 0.0, 0.0])
    state = np.concatenate([np.zeros(7), start])[None]
    chunk = np.zeros((1, 1, 3, 8))
    chunk[..., 0] = 0.01  # +1 cm along x per step
    chunk[..., 5] = 0.1  # +0.1 rad about z per step
    traj = fk.predict({"state": torch.as_tensor(state)}, torch.as_tensor(chunk))[0, 0].numpy()
    np.testing.assert_allclose(traj[:, 0], [0.41, 0.42, 0.43], atol=1e-6)
    yaw = 2 * np.arctan2(traj[:, 6], traj[:, 3])
    np.testing.assert_allclose(yaw, [0.1, 0.2, 0.3], atol=1e-6)
