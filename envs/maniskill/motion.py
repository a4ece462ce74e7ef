"""Motion primitives shared by the scripted Fetch experts and their subtask scripts: the rest posture, the
:class:`Command` one control step sends, the frame helper :func:`rotation`, and :class:`FetchMotion` (Pinocchio IK
and base-pose readout on ManiSkill's ``fetch.urdf``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dt_gym.embodiment import FETCH, FETCH_ARM_JOINTS
from dt_gym.envs.maniskill.tasks import FETCH_REST_QPOS
from dt_gym.geometry import matrix_to_quat, pose_compose, pose_inverse, pose_to_se2, quat_angle, se2_to_pose, wrap_angle
from dt_gym.kinematics import RobotKinematics

__all__ = ["FetchMotion", "Command", "rotation", "ARM_REST", "TORSO_ARM_REST", "REVERSE_RANGE", "JOINT_STEP",
           "GRIP_OPEN", "GRIP_CLOSED", "NEAR"]

_REST = np.asarray(FETCH_REST_QPOS)
_ARM_IDX = np.array([5, 7, 8, 9, 10, 11, 12])  # sim qpos indices of the 7 arm joints (FETCH_ARM_JOINTS order)
ARM_REST = _REST[_ARM_IDX]
_HEAD_IDX, _TORSO_IDX = (4, 6), 3
TORSO_ARM_REST = np.concatenate([_REST[[_TORSO_IDX]], ARM_REST])  # (8,) the IK joints at reset: torso + arm
GRIP_OPEN, GRIP_CLOSED = 1.0, -1.0
NEAR = 0.15  # m: inside this radius the base stops steering towards the goal point
REVERSE_RANGE = 1.2  # m: the base backs up to goals behind it that are closer than this
JOINT_STEP = 0.04  # rad: the largest joint motion one control step achieves with a = +-1 (measured)
_CONTINUOUS = np.array([False, False, True, False, True, False, True])  # upperarm, forearm, wrist roll
_KIN_CACHE: dict[str, RobotKinematics] = {}


def _kinematics() -> RobotKinematics:
    if "fetch" not in _KIN_CACHE:
        _KIN_CACHE["fetch"] = RobotKinematics(FETCH.urdf_path(), ("torso_lift_joint",) + FETCH_ARM_JOINTS,
                                              FETCH.ee_frame)
    return _KIN_CACHE["fetch"]


def rotation(x_axis, y_axis) -> np.ndarray:
    """(4,) quaternion of the frame whose x axis (gripper approach) and y axis (finger closing) are given."""
    x = np.asarray(x_axis, dtype=np.float64)
    x = x / np.linalg.norm(x)
    y = np.asarray(y_axis, dtype=np.float64)
    y = y - np.dot(y, x) * x
    y = y / np.linalg.norm(y)
    return matrix_to_quat(np.stack([x, y, np.cross(x, y)], axis=1))


@dataclass
class Command:
    """One step of a script: arm joint targets (7,) or ``None`` (hold), gripper, base forward velocity / yaw rate."""

    arm: np.ndarray | None = None
    grip: float = GRIP_OPEN
    v: float = 0.0  # m/s
    w: float = 0.0  # rad/s


class FetchMotion:
    """Reads the Fetch state from a :class:`FetchSetTableEnv` and turns targets into normalized actions.

    All poses are world-frame ``[x, y, z, qw, qx, qy, qz]`` unless named ``*_base`` (Fetch ``base_link`` frame,
    which coincides with the URDF root because the virtual base joints are not part of the kinematic chain).
    """

    def __init__(self, sim_env):
        self.sim = sim_env
        self.kin = _kinematics()

    # ------------------------------------------------------------------ state
    def qpos(self) -> np.ndarray:
        return self.sim.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)

    def base_pose(self) -> np.ndarray:
        """(7,) ``base_link`` pose."""
        return self.sim.agent.base_link.pose.raw_pose[0].cpu().numpy().astype(np.float64)

    def base_se2(self) -> np.ndarray:
        """(3,) planar ``base_link`` pose ``(x, y, yaw)``."""
        return pose_to_se2(self.base_pose())

    def arm_joints(self) -> np.ndarray:
        """(7,) measured arm joints (FETCH_ARM_JOINTS order)."""
        return self.qpos()[_ARM_IDX]

    def arm_q(self) -> np.ndarray:
        """(8,) torso + 7 arm joints, the IK joint order."""
        q = self.qpos()
        return np.concatenate([[q[_TORSO_IDX]], q[_ARM_IDX]])

    def ee_pose(self) -> np.ndarray:
        """(7,) gripper_link pose (FK of the measured joints composed with the measured base pose)."""
        return pose_compose(self.base_pose(), self.kin.fk(self.arm_q()))

    # ------------------------------------------------------------------ IK
    def ik_step(self, target_world: np.ndarray, max_lin: float, max_ang: float) -> tuple[np.ndarray, float, float]:
        """Arm joints (7,) for the point ``max_lin`` m / ``max_ang`` rad along the way from the current gripper pose to
        ``target_world``; also the remaining position (m) and rotation (rad) errors."""
        base = self.base_pose()
        target = pose_compose(pose_inverse(base), target_world)
        q8 = self.arm_q()
        cur = self.kin.fk(q8)
        d = target[:3] - cur[:3]
        dist = float(np.linalg.norm(d))
        q_t = target[3:] if np.dot(target[3:], cur[3:]) >= 0 else -target[3:]
        ang = float(quat_angle(cur[3:], q_t))
        s = min(1.0, max_lin / max(dist, 1e-9), max_ang / max(ang, 1e-9))
        way = np.empty(7)
        way[:3] = cur[:3] + s * d
        way[3:] = _slerp(cur[3:], q_t, s)
        sol, _, _ = self.kin.ik(q8, way, active=FETCH_ARM_JOINTS, iters=40, rot_weight=0.5)
        return sol[1:], dist, ang

    def plan(self, target_world: np.ndarray, base_se2: np.ndarray | None = None, seeds: int = 8,
             rng: np.random.Generator | None = None, seed_q: np.ndarray | None = None,
             from_q: np.ndarray | None = None) -> np.ndarray | None:
        """Arm joints (7,) putting the gripper at ``target_world`` when the base is at ``base_se2`` (default: where
        it is now), closest (max joint change) to the current arm (``from_q``: to these (8,) torso + arm joints
        instead) among IK solutions from several seeds (``seed_q`` first if given); ``None`` if no seed converges
        (< 3 mm, < 0.02 rad)."""
        base = self.base_pose() if base_se2 is None else se2_to_pose(base_se2)
        if base_se2 is not None:
            base[2] = self.base_pose()[2]  # base_link height is fixed
        target = pose_compose(pose_inverse(base), target_world)
        q8 = self.arm_q() if from_q is None else np.asarray(from_q, dtype=np.float64)
        rng = rng or np.random.default_rng(0)
        best, best_cost = None, np.inf
        fixed = [np.concatenate([q8[:1], seed_q])] if seed_q is not None else []
        fixed += [q8.copy(), np.concatenate([q8[:1], ARM_REST])]
        for k in range(seeds + len(fixed) - 2):
            seed = fixed[k] if k < len(fixed) else np.concatenate([q8[:1], ARM_REST + rng.normal(0.0, 0.8, 7)])
            sol, pe, re = self.kin.ik(seed, target, active=FETCH_ARM_JOINTS, iters=200, rot_weight=0.5)
            if pe > 3e-3 or re > 2e-2:
                continue
            d = sol[1:] - q8[1:]
            d[_CONTINUOUS] = wrap_angle(d[_CONTINUOUS])  # a continuous joint takes the short way round
            cost = float(np.max(np.abs(d)))
            if cost < best_cost:
                best, best_cost = q8[1:] + d, cost
        return best

    # ------------------------------------------------------------------ action
    def action(self, cmd: Command) -> np.ndarray:
        q = self.qpos()
        a = np.zeros(FETCH.action_dim)
        if cmd.arm is not None:
            # pd_joint_delta_pos sets the PD target to measured + 0.1 * a, and the joint covers ~40% of that in one
            # control step (measured), so a = dq / 0.04 moves the joint by ~dq; |dq| <= 0.04 rad per step
            a[:7] = np.clip((np.asarray(cmd.arm) - q[_ARM_IDX]) / JOINT_STEP, -1.0, 1.0)
        a[7] = cmd.grip
        a[8] = np.clip((_REST[_HEAD_IDX[0]] - q[_HEAD_IDX[0]]) / 0.1, -1, 1)  # head pan held at rest
        a[9] = np.clip((_REST[_HEAD_IDX[1]] - q[_HEAD_IDX[1]]) / 0.1, -1, 1)  # head tilt held at rest
        a[10] = np.clip((_REST[_TORSO_IDX] + 0.005 - q[_TORSO_IDX]) / 0.1, -1, 1)  # torso pinned at its top
        a[11] = np.clip(cmd.v / 1.0, -1.0, 1.0)
        a[12] = np.clip(cmd.w / 3.14, -1.0, 1.0)
        return a


def _slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    dot = float(np.clip(np.dot(q0, q1), -1.0, 1.0))
    if dot > 0.9995:
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    th = np.arccos(dot)
    return (np.sin((1 - s) * th) * q0 + np.sin(s * th) * q1) / np.sin(th)
