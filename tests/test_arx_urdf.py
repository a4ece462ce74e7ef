"""The generated ARX LIFT URDFs: committed files are up to date, names match the embodiment, Pinocchio FK agrees
with PyBullet's link frames."""

import numpy as np
import pytest

from dt_gym.embodiment import ARX_ARM_JOINTS, ARX_LIFT
from dt_gym.envs.pybullet import urdf_builder
from dt_gym.geometry import quat_angle, quat_from_xyzw
from dt_gym.kinematics import RobotKinematics

pybullet = pytest.importorskip("pybullet", reason="pybullet is needed for the PyBullet FK comparison")

ALL_JOINTS = ("base_x", "base_y", "base_yaw", "lift", *ARX_ARM_JOINTS, "finger_left_joint", "finger_right_joint")
FRAMES = ("ee_link", "link6", "base_link", "lift_link", "head_camera_link", "wrist_camera_link", "finger_left")


def test_committed_urdfs_equal_fresh_generation(tmp_path):
    fresh = urdf_builder.write_assets(tmp_path)
    for path in fresh:
        committed = urdf_builder.asset_dir() / path.name
        assert committed.read_text() == path.read_text(), (
            f"{committed} is stale: run `python -m dt_gym.envs.pybullet.urdf_builder`")
    assert ARX_LIFT.urdf_path() == urdf_builder.asset_dir() / urdf_builder.ROBOT_FILE


def test_generation_is_deterministic():
    assert urdf_builder.robot_urdf() == urdf_builder.robot_urdf()
    assert urdf_builder.cabinet_urdf() == urdf_builder.cabinet_urdf()


def test_joint_names_types_and_limits_match_the_embodiment():
    kin = RobotKinematics(ARX_LIFT.urdf_path(), ALL_JOINTS, ARX_LIFT.ee_frame)
    # revolute base_yaw, not continuous: one configuration value per joint
    assert kin.model.nq == kin.model.nv == len(ALL_JOINTS)
    for name, _ in ARX_LIFT.joint_state:
        assert name in kin.joints
    for name, _ in ARX_LIFT.joint_delta_action:
        assert name in kin.joints
    lo, hi = dict(zip(kin.joints, kin.lower)), dict(zip(kin.joints, kin.upper))
    assert (lo["lift"], hi["lift"]) == pytest.approx((0.0, 0.38))
    assert hi["finger_left_joint"] + hi["finger_right_joint"] == pytest.approx(0.088)
    assert hi["base_yaw"] - lo["base_yaw"] > 100
    for frame in ("ee_link", "head_camera_link", "wrist_camera_link"):
        assert kin.model.existFrame(frame)


@pytest.fixture(scope="module")
def bullet_robot():
    client = pybullet.connect(pybullet.DIRECT)
    robot = pybullet.loadURDF(str(ARX_LIFT.urdf_path()), useFixedBase=True, physicsClientId=client)
    joints, links = {}, {}
    for j in range(pybullet.getNumJoints(robot, physicsClientId=client)):
        info = pybullet.getJointInfo(robot, j, physicsClientId=client)
        joints[info[1].decode()] = j
        links[info[12].decode()] = j
    yield client, robot, joints, links
    pybullet.disconnect(client)


def test_pinocchio_fk_matches_pybullet_link_frames(bullet_robot):
    client, robot, joints, links = bullet_robot
    kin = RobotKinematics(ARX_LIFT.urdf_path(), ALL_JOINTS, ARX_LIFT.ee_frame)
    rng = np.random.default_rng(0)
    lo = np.where(np.isfinite(kin.lower), kin.lower, -3.0)
    hi = np.where(np.isfinite(kin.upper), kin.upper, 3.0)
    lo[:3], hi[:3] = [-3.0, -3.0, -6.0], [3.0, 3.0, 6.0]  # the base range itself is +-50 m, +-100 rad
    max_pos, max_rot = 0.0, 0.0
    for _ in range(60):
        q = rng.uniform(lo, hi)
        for name, v in zip(ALL_JOINTS, q):
            pybullet.resetJointState(robot, joints[name], v, physicsClientId=client)
        for frame in FRAMES:
            st = pybullet.getLinkState(robot, links[frame], computeForwardKinematics=True, physicsClientId=client)
            pin_pose = kin.fk(q, frame)
            max_pos = max(max_pos, float(np.linalg.norm(pin_pose[:3] - np.array(st[4]))))
            max_rot = max(max_rot, float(quat_angle(pin_pose[3:], quat_from_xyzw(st[5]))))
    assert max_pos < 1e-6
    assert max_rot < 1e-5


def test_ee_pose_in_base_frame_with_base_joints_at_zero(bullet_robot):
    """FK of (lift, arm) with base joints at 0 is the EE pose in the base frame, whatever the base pose."""
    client, robot, joints, links = bullet_robot
    from dt_gym.geometry import pose_compose, pose_inverse

    arm_kin = RobotKinematics(ARX_LIFT.urdf_path(), ("lift", *ARX_ARM_JOINTS), ARX_LIFT.ee_frame)
    q = np.array([0.2, 0.3, 1.5, 1.2, -0.3, 0.2, 0.1])
    for name, v in zip(("base_x", "base_y", "base_yaw", "lift", *ARX_ARM_JOINTS), [1.0, -2.0, 2.5, *q]):
        pybullet.resetJointState(robot, joints[name], v, physicsClientId=client)

    def world(frame):
        st = pybullet.getLinkState(robot, links[frame], computeForwardKinematics=True, physicsClientId=client)
        return np.concatenate([st[4], quat_from_xyzw(st[5])])

    rel = pose_compose(pose_inverse(world("base_link")), world("ee_link"))
    fk = arm_kin.fk(q)
    np.testing.assert_allclose(fk[:3], rel[:3], atol=1e-6)
    assert quat_angle(fk[3:], rel[3:]) < 1e-5


def test_cabinet_urdf_has_drawer_and_handle():
    client = pybullet.connect(pybullet.DIRECT)
    try:
        cab = pybullet.loadURDF(str(urdf_builder.asset_dir() / urdf_builder.CABINET_FILE), useFixedBase=True,
                                physicsClientId=client)
        info = {pybullet.getJointInfo(cab, j, physicsClientId=client)[1].decode():
                pybullet.getJointInfo(cab, j, physicsClientId=client) for j in range(2)}
        assert info["drawer_joint"][2] == pybullet.JOINT_PRISMATIC
        assert info["drawer_joint"][9] == pytest.approx(urdf_builder.DRAWER_TRAVEL)
        assert info["handle_joint"][2] == pybullet.JOINT_FIXED
        # the handle sits at drawer height, in front of (at -x of) the cabinet's front face
        st = pybullet.getLinkState(cab, 1, computeForwardKinematics=True, physicsClientId=client)
        assert st[4][2] == pytest.approx(urdf_builder.DRAWER_HEIGHT)
        assert st[4][0] < -urdf_builder.CABINET_SIZE[0] / 2
    finally:
        pybullet.disconnect(client)
