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

import numpy as np

from dt_gym.embodiment import FETCH
from dt_gym.envs.maniskill.expert_scripts import SCRIPTS
from dt_gym.envs.maniskill.motion import ARM_REST, GRIP_OPEN, JOINT_STEP, NEAR, REVERSE_RANGE, Command, FetchMotion
from dt_gym.experts import ExpertNoise, ScriptedExpert
from dt_gym.geometry import (
    pose_compose,
    pose_inverse,
    wrap_angle,
)

__all__ = ["FetchSetTableExpert", "make_set_table_expert"]


class FetchSetTableExpert(ScriptedExpert):
    """The privileged expert of one synthetic set-table subtask (see the module docstring).

    Args:
        adapter: the :class:`dt_gym.envs.maniskill.adapter.FetchGymAdapter` around a ``FetchSetTableEnv``, already
            reset to the episode to solve.
        noise: :class:`ExpertNoise` (``None``: clean).
        seed: seed of the noise generator.
    """

    def __init__(self, adapter, noise: ExpertNoise | None = None, seed: int | None = None):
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
        self._last_grip = GRIP_OPEN
        self.primitive = ""  # the primitive behind the latest command (relabel-check's breakdown reads it)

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
        # the script reads the live state every step, so this is the clean expert's action here (a DART label)
        self.intended_action = np.asarray(a, np.float32).copy()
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

    def drive_to(self, xy, yaw: float | None, grip: float = GRIP_OPEN, arm: np.ndarray | None = None,
                 pos_tol: float = 0.03, yaw_tol: float = 0.04, v_max: float = 0.6, max_steps: int = 120,
                 arm_radius: float = np.inf, arm_yaw: float = 0.6) -> Iterator[Command]:
        """Drive the unicycle base to ``(xy, yaw)`` while the arm moves in joint space towards ``arm`` once the base
        is within ``arm_radius`` of the goal and ``arm_yaw`` of its final heading (whole-body pre-shaping that does
        not swing an unfolded arm through a turn; ``None`` holds the arm).

        Far from the goal the base turns towards it and drives forward; within ``NEAR`` it only drives along its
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
            if rho > NEAR or yaw is None:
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
            self.primitive = "drive_to"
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
            self.primitive = "move_ee"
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
            self.primitive = "track"
            yield Command(arm=q_arm, grip=grip, v=v, w=w)

    def move_joints(self, q_arm, grip: float, tol: float = 0.03, max_steps: int = 60, base=None
                    ) -> Iterator[Command]:
        """Joint-space move of the 7 arm joints to ``q_arm`` (rate limited, so the path is a straight line)."""
        q_goal = np.asarray(q_arm, dtype=np.float64)
        for _ in range(max_steps):
            if np.max(np.abs(q_goal - self.motion.arm_joints())) < tol:
                return
            v, w = base() if base is not None else (0.0, 0.0)
            self.primitive = "move_joints"
            yield Command(arm=self._arm_towards(q_goal), grip=grip, v=v, w=w)

    def hold(self, steps: int, grip: float, arm: np.ndarray | None = None) -> Iterator[Command]:
        arm = self.motion.arm_joints() if arm is None else arm
        for _ in range(steps):
            self.primitive = "hold"
            yield Command(arm=arm, grip=grip)

    def settle(self, grip: float, max_steps: int = 40) -> Iterator[Command]:
        """Hold the rest pose until the env reports success (or give up after ``max_steps``)."""
        for _ in range(max_steps):
            if self.adapter._last_info.get("success", False):
                return
            self.primitive = "settle"
            yield Command(arm=ARM_REST, grip=grip)


def make_set_table_expert(adapter, noise: ExpertNoise | None = None, seed: int | None = None) -> FetchSetTableExpert:
    """The ``make_expert`` factory of the synthetic set-table envs."""
    return FetchSetTableExpert(adapter, noise=noise, seed=seed)

