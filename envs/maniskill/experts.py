"""Scripted whole-body Fetch experts for the six synthetic set-table subtasks.

Each expert is a privileged, closed-loop script (it reads the true simulator state every step) built from four
primitives: drive the unicycle base to a pose, move the gripper along a straight Cartesian segment (Pinocchio
damped-least-squares IK on ManiSkill's ``fetch.urdf`` through :class:`dt_gym.kinematics.RobotKinematics`), move
the arm in joint space, and open / close the gripper. Base and arm move together where the geometry needs it:
the base backs away while pulling the drawer, drives forward while pushing it shut, and keeps the door handle
within reach while the arm swings the fridge door. Every script ends like MS-HAB's success rule wants: the arm
back in the rest pose (gripper at the carry point, an object held for the picks) and the robot still.

:class:`ExpertNoise` corrupts the expert for failed / recovered trials: Gaussian action noise, offsets of the
Cartesian goals (grasp points, handles) and random smooth perturbation segments.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from dt_gym.experts import ExpertNoise, ScriptedExpert
from dt_gym.embodiment import FETCH, FETCH_ARM_JOINTS
from dt_gym.envs.maniskill.tasks import FETCH_REST_QPOS
from dt_gym.geometry import (
    matrix_to_quat,
    pose_compose,
    pose_inverse,
    pose_to_se2,
    quat_angle,
    se2_to_pose,
    wrap_angle,
)
from dt_gym.kinematics import RobotKinematics

__all__ = ["FetchSetTableExpert", "FetchMotion", "Command", "rotation", "make_set_table_expert", "ARM_REST",
           "REVERSE_RANGE"]

_REST = np.asarray(FETCH_REST_QPOS)
_ARM_IDX = np.array([5, 7, 8, 9, 10, 11, 12])  # sim qpos indices of the 7 arm joints (FETCH_ARM_JOINTS order)
ARM_REST = _REST[_ARM_IDX]
_HEAD_IDX, _TORSO_IDX = (4, 6), 3
_GRIP_OPEN, _GRIP_CLOSED = 1.0, -1.0
_NEAR = 0.15  # m: inside this radius the base stops steering towards the goal point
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
    grip: float = _GRIP_OPEN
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
             rng: np.random.Generator | None = None, seed_q: np.ndarray | None = None) -> np.ndarray | None:
        """Arm joints (7,) putting the gripper at ``target_world`` when the base is at ``base_se2`` (default: where
        it is now), closest (max joint change) to the current arm among IK solutions from several seeds (``seed_q``
        first if given); ``None`` if no seed converges (< 3 mm, < 0.02 rad)."""
        base = self.base_pose() if base_se2 is None else se2_to_pose(base_se2)
        if base_se2 is not None:
            base[2] = self.base_pose()[2]  # base_link height is fixed
        target = pose_compose(pose_inverse(base), target_world)
        q8 = self.arm_q()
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


class FetchSetTableExpert(ScriptedExpert):
    """The privileged expert of one synthetic set-table subtask (see the module docstring).

    Args:
        adapter: the :class:`dt_gym.envs.maniskill.adapter.FetchGymAdapter` around a ``FetchSetTableEnv``, already
            reset to the episode to solve.
        noise: :class:`ExpertNoise` (``None``: clean).
        seed: seed of the noise generator.
    """

    def __init__(self, adapter, noise: ExpertNoise | None = None, seed: int | None = None):
        from dt_gym.envs.maniskill.expert_scripts import SCRIPTS

        self.adapter = adapter
        self.sim = adapter.sim_env
        self.noise = noise or ExpertNoise()
        self.rng = np.random.default_rng(seed)
        self.motion = FetchMotion(self.sim)
        self.subtask = self.sim.subtask
        # one Cartesian goal offset per episode: a noisy expert misjudges where the handle / object is
        self.goal_offset = (self.rng.normal(0.0, self.noise.waypoint_std, 3) if self.noise.waypoint_std > 0
                            else np.zeros(3))
        self._perturb_left = 0
        self._perturb = np.zeros(FETCH.action_dim)
        self._script: Iterator[Command] = SCRIPTS[self.subtask.name](self)
        self.done = False
        self._last_grip = _GRIP_OPEN

    def act(self, obs: dict, info: dict) -> np.ndarray:
        if self.done:
            cmd = Command(arm=None, grip=self._last_grip)
        else:
            try:
                cmd = next(self._script)
            except StopIteration:
                self.done = True
                cmd = Command(arm=None, grip=self._last_grip)
        self._last_grip = cmd.grip
        a = self.motion.action(cmd)
        return self._corrupt(a).astype(np.float32)

    def _corrupt(self, a: np.ndarray) -> np.ndarray:
        n = self.noise
        if n.is_clean:
            return a
        if n.action_std > 0:
            a = a + self.rng.normal(0.0, n.action_std, a.shape)
        if self._perturb_left == 0 and n.perturb_prob > 0 and self.rng.random() < n.perturb_prob:
            self._perturb_left = n.perturb_steps
            self._perturb = self.rng.uniform(-n.perturb_scale, n.perturb_scale, a.shape)
            self._perturb[7:11] = 0.0  # leave gripper, head and torso alone: perturb the arm and the base
        if self._perturb_left > 0:
            a = a + self._perturb
            self._perturb_left -= 1
        return np.clip(a, -1.0, 1.0)  # the expert keeps its own output inside the action space

    # ------------------------------------------------------------------ primitives (generators of Commands)
    def _arm_towards(self, q_goal: np.ndarray | None) -> np.ndarray | None:
        """The next rate-limited joint-space step towards ``q_goal`` (``None``: hold the current joints)."""
        q = self.motion.arm_joints()
        if q_goal is None:
            return q
        err = np.asarray(q_goal) - q
        return q + err * min(1.0, JOINT_STEP / max(np.max(np.abs(err)), 1e-9))

    def drive_to(self, xy, yaw: float | None, grip: float = _GRIP_OPEN, arm: np.ndarray | None = None,
                 pos_tol: float = 0.03, yaw_tol: float = 0.04, v_max: float = 0.6, max_steps: int = 120,
                 arm_radius: float = np.inf, arm_yaw: float = 0.6) -> Iterator[Command]:
        """Drive the unicycle base to ``(xy, yaw)`` while the arm moves in joint space towards ``arm`` once the base
        is within ``arm_radius`` of the goal and ``arm_yaw`` of its final heading (whole-body pre-shaping that does
        not swing an unfolded arm through a turn; ``None`` holds the arm).

        Far from the goal the base turns towards it and drives forward; within ``_NEAR`` it only drives along its
        heading and turns to ``yaw`` (a unicycle cannot side-step: the remaining lateral error, a few cm, is left
        to the arm, whose targets are world poses). ``yaw=None`` passes through ``xy`` without turning.
        """
        goal = np.asarray(xy, dtype=np.float64)
        u0 = goal - self.motion.base_se2()[:2]
        u0 = u0 / max(np.linalg.norm(u0), 1e-9)
        for _ in range(max_steps):
            x, y, th = self.motion.base_se2()
            d = goal - np.array([x, y])
            rho = float(np.linalg.norm(d))
            if yaw is None and (rho <= pos_tol or np.dot(d, u0) < 0.0):  # reached or passed the via point
                return
            ready = yaw is not None and rho < arm_radius and abs(wrap_angle(yaw - th)) < arm_yaw
            q_arm = self._arm_towards(arm if ready else None)
            if rho > _NEAR or yaw is None:
                alpha = wrap_angle(np.arctan2(d[1], d[0]) - th)
                sign = 1.0
                if abs(alpha) > 0.5 * np.pi and rho < REVERSE_RANGE:  # goal behind: back up, do not turn round
                    alpha, sign = wrap_angle(alpha + np.pi), -1.0
                # turn on the spot first, then drive straight (the path the planner checked for clearance)
                v = 0.0 if abs(alpha) > 0.35 else sign * min(v_max, 2.0 * rho + 0.05) * np.cos(alpha)
                w = float(np.clip(3.0 * alpha, -2.0, 2.0))
            else:
                along = float(np.dot(d, [np.cos(th), np.sin(th)]))
                err = wrap_angle(yaw - th)
                if abs(along) < pos_tol and abs(err) < yaw_tol:
                    return
                v = float(np.clip(2.5 * along, -0.3, 0.3))
                w = float(np.clip(3.0 * err, -2.0, 2.0))
                if abs(err) >= yaw_tol:
                    w = float(np.sign(w) * max(abs(w), 0.15))
            yield Command(arm=q_arm, grip=grip, v=v, w=w)

    def move_ee(self, target, grip: float, tol: float = 0.01, ang_tol: float = 0.05, lin_speed: float = 0.35,
                ang_speed: float = 1.5, max_steps: int = 60, base=None) -> Iterator[Command]:
        """Straight-line Cartesian move of the gripper to ``target`` (world pose, or a callable returning one);
        ``base``: optional callable returning ``(v, w)`` each step (whole-body motion)."""
        dt = FETCH.control_dt
        history = []
        for _ in range(max_steps):
            tgt = target() if callable(target) else target
            q_arm, dist, ang = self.motion.ik_step(tgt, lin_speed * dt, ang_speed * dt)
            if dist < tol and ang < ang_tol:
                return
            history.append(dist + 0.1 * ang)
            if len(history) > 8 and history[-9] - history[-1] < 0.002:  # stalled (target out of reach): move on
                return
            v, w = base() if base is not None else (0.0, 0.0)
            yield Command(arm=q_arm, grip=grip, v=v, w=w)

    def track(self, target, grip: float, done, nominal: tuple[float, float] = (0.6, 0.0), max_steps: int = 80,
              lin_speed: float = 0.3, v_max: float = 0.3, w_max: float = 1.0) -> Iterator[Command]:
        """Whole-body tracking of a moving gripper target (a callable returning a world pose): the arm follows it
        by IK while the base drives and turns to keep it at ``nominal`` (x ahead, y left, m) in the base frame.
        Ends when ``done()`` is true."""
        dt = FETCH.control_dt
        for _ in range(max_steps):
            if done():
                return
            tgt = target()
            q_arm, _, _ = self.motion.ik_step(tgt, lin_speed * dt, 3.0 * dt)
            rel = pose_compose(pose_inverse(self.motion.base_pose()), tgt)[:3]
            v = float(np.clip(2.0 * (rel[0] - nominal[0]), -v_max, v_max))
            w = float(np.clip(2.0 * np.arctan2(rel[1] - nominal[1], max(rel[0], 0.2)), -w_max, w_max))
            yield Command(arm=q_arm, grip=grip, v=v, w=w)

    def move_joints(self, q_arm, grip: float, tol: float = 0.03, max_steps: int = 60, base=None
                    ) -> Iterator[Command]:
        """Joint-space move of the 7 arm joints to ``q_arm`` (rate limited, so the path is a straight line)."""
        q_goal = np.asarray(q_arm, dtype=np.float64)
        for _ in range(max_steps):
            if np.max(np.abs(q_goal - self.motion.arm_joints())) < tol:
                return
            v, w = base() if base is not None else (0.0, 0.0)
            yield Command(arm=self._arm_towards(q_goal), grip=grip, v=v, w=w)

    def hold(self, steps: int, grip: float, arm: np.ndarray | None = None) -> Iterator[Command]:
        arm = self.motion.arm_joints() if arm is None else arm
        for _ in range(steps):
            yield Command(arm=arm, grip=grip)

    def settle(self, grip: float, max_steps: int = 40) -> Iterator[Command]:
        """Hold the rest pose until the env reports success (or give up after ``max_steps``)."""
        for _ in range(max_steps):
            if self.adapter._last_info.get("success", False):
                return
            yield Command(arm=ARM_REST, grip=grip)


def make_set_table_expert(adapter, noise: ExpertNoise | None = None, seed: int | None = None) -> FetchSetTableExpert:
    """The ``make_expert`` factory of the synthetic set-table envs."""
    return FetchSetTableExpert(adapter, noise=noise, seed=seed)

