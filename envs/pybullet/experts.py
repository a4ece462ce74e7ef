"""Privileged whole-body experts for the ARX LIFT tasks, step by step (``act(obs, info)`` -> next action).

Each expert is a phase machine written as a Python generator (:meth:`WholeBodyExpert.script`) that yields one
normalized action per ``env.step``; the collector drives it through the env, so observations are recorded
exactly as a learned policy would see them. Per step:

* **base**: P-control (with velocity feed-forward on moving goals) of the *odometry estimate*
  ``info["base_pose"]`` toward a world-frame base goal, clipped to 0.2 m/s and 0.45 rad/s;
* **lift**: step the lift target toward a goal (<= 0.01 m per step);
* **arm**: toward a joint goal, or Pinocchio damped-least-squares IK (:class:`dt_gym.kinematics.RobotKinematics`
  on the same URDF) of a world-frame EE goal, solved for the base pose *predicted after this step* (estimate +
  lagged velocity), so the arm compensates the base motion; clipped to 0.12 rad per step.

Privileged inputs: object / handle poses from the simulator and the robot's own controller targets (the
integral of its past commands). The base pose comes from the noisy odometry, as on a real robot.

Noise (:class:`dt_gym.experts.ExpertNoise`) adds Gaussian action noise, Gaussian offsets on the Cartesian
goals (grasp, place, handle) and random smooth perturbation segments; noisy experts also fail, which Stage II
world-model training needs (paper, "Stage II: World Model Training").
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable, Generator

import numpy as np

from dt_gym.embodiment import ARX_ARM_JOINTS, ARX_LIFT
from dt_gym.envs.pybullet.robot import BASE_JOINTS
from dt_gym.envs.pybullet.urdf_builder import ARM_MOUNT
from dt_gym.experts import ExpertNoise, ScriptedExpert
from dt_gym.geometry import matrix_to_quat, wrap_angle
from dt_gym.kinematics import RobotKinematics

__all__ = ["WholeBodyExpert", "PickPlaceExpert", "DrawerExpert", "EXPERTS", "make_expert"]

KIN_JOINTS = (*BASE_JOINTS, "lift", *ARX_ARM_JOINTS)  # order of RobotKinematics values: base (3), lift, arm (6)
V_MAX, W_MAX = ARX_LIFT.action_scale[0], ARX_LIFT.action_scale[2]  # 0.2 m/s, 0.45 rad/s
DLIFT_MAX, DQ_MAX = ARX_LIFT.action_scale[3], ARX_LIFT.action_scale[4]  # 0.01 m, 0.12 rad per step
DT = ARX_LIFT.control_dt
ARM_Y = ARM_MOUNT[1]  # lateral offset of the arm in the base frame
ARM_SEED = np.array([0.0, 2.0, 1.6, -0.4, 0.0, 0.0])  # IK seed: elbow-up posture in front of the base
OPEN, CLOSED = 1.0, -1.0  # normalized grip commands
BASE_GAIN = 2.0  # 1/s, P gain of the base position loop
YAW_GAIN = 2.0  # 1/s, P gain of the base yaw loop


def _pose(position, R) -> np.ndarray:
    return np.concatenate([np.asarray(position, dtype=np.float64), matrix_to_quat(np.asarray(R))])


def topdown_rotation(yaw: float = 0.0) -> np.ndarray:
    """``(3, 3)`` TCP orientation for a top-down grasp: approach axis (TCP x) down, fingers along ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.column_stack([(0.0, 0.0, -1.0), (-s, c, 0.0), (c, s, 0.0)])


def handle_rotation(approach) -> np.ndarray:
    """``(3, 3)`` TCP orientation for a horizontal handle grasp along ``approach``, fingers closing vertically."""
    a = np.asarray(approach, dtype=np.float64)
    a = a / np.linalg.norm(a)
    z = np.array([0.0, 0.0, 1.0])
    return np.column_stack([a, z, np.cross(a, z)])


class WholeBodyExpert(ScriptedExpert):
    """Base class: the per-step whole-body command, noise injection and the generator plumbing.

    Args:
        env: the unwrapped :class:`~dt_gym.envs.pybullet.env.ArxLiftEnv` (read for privileged state).
        noise: corruption to inject (``None``: the clean expert).
        seed: seed of the expert's noise generator.

    Attributes:
        phase: name of the current phase (for logs and debugging).
        done: set once the script has finished.
    """

    def __init__(self, env, noise: ExpertNoise | None = None, seed: int | None = None):
        self.env = env
        self.noise = noise if noise is not None else ExpertNoise()
        if not isinstance(self.noise, ExpertNoise):
            raise TypeError(f"noise must be an ExpertNoise or None, got {type(noise).__name__}")
        self.rng = np.random.default_rng(seed)
        self.kin = RobotKinematics(ARX_LIFT.urdf_path(), KIN_JOINTS, ARX_LIFT.ee_frame)
        self.reset()

    def reset(self) -> None:
        """Start the script over (call after ``env.reset`` to reuse the expert; the noise stream continues)."""
        self.done = False
        self.phase = "start"
        self._info: dict = {}
        self._script: Generator[np.ndarray, None, None] | None = None  # created at the first act()
        self._grip = OPEN
        self._perturb: list[np.ndarray] = []

    # ------------------------------------------------------------------ ScriptedExpert API
    def act(self, obs: dict, info: dict) -> np.ndarray:
        self._info = info
        if self._script is None:
            self._script = self.script()
        if not self._perturb and self.noise.perturb_prob > 0 and not self.done:
            if self.rng.random() < self.noise.perturb_prob:
                self._perturb = self._perturbation_segment()
        if self._perturb:
            a = self._perturb.pop(0)
            a[10] = self._grip  # perturb the motion, not the grip: a dropped object should come from motion
        elif self.done:
            a = self._hold()
        else:
            try:
                a = next(self._script)
            except StopIteration:
                self.done, self.phase = True, "done"
                a = self._hold()
        self._grip = float(a[10])
        if self.noise.action_std > 0:
            a = a + self.noise.action_std * self.rng.standard_normal(a.shape)
        # The expert's own command: keep it inside the action space (this is not user input being clipped).
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    @abc.abstractmethod
    def script(self) -> Generator[np.ndarray, None, None]:
        """The phase machine: yields one normalized ``(11,)`` action per step."""

    # ------------------------------------------------------------------ per-step whole-body command
    @property
    def robot(self):
        return self.env.robot

    @property
    def base_pose(self) -> np.ndarray:
        """``(3,)`` odometry estimate ``(x, y, yaw)`` of the latest info."""
        return np.asarray(self._info["base_pose"], dtype=np.float64)

    def observe(self, info: dict) -> None:
        """Read the base pose of ``info`` for the next :meth:`command`, without running the script (the state-only
        labeller, :mod:`dt_gym.envs.pybullet.expert_labels`, drives the controller this way)."""
        self._info = info

    def _hold(self) -> np.ndarray:
        a = np.zeros(ARX_LIFT.action_dim)
        a[10] = self._grip
        return a

    def command(self, base_goal=None, ee_goal=None, lift_goal=None, grip: float = OPEN, arm_goal=None,
                base_velocity=None) -> np.ndarray:
        """Normalized ``(11,)`` action toward the goals (``None``: hold that part still).

        Args:
            base_goal: ``(3,)`` world ``(x, y, yaw)``.
            ee_goal: ``(7,)`` world TCP pose (ignored when ``arm_goal`` is given).
            lift_goal: lift height (m).
            grip: normalized grip command (-1 closed, +1 open).
            arm_goal: ``(6,)`` arm joint goal (rad).
            base_velocity: ``(3,)`` world-frame velocity of a moving ``base_goal`` (feed-forward).
        """
        b = self.base_pose
        twist = np.zeros(3)
        if base_goal is not None:
            c, s = math.cos(b[2]), math.sin(b[2])
            e = np.asarray(base_goal[:2]) - b[:2]
            ff = np.zeros(3) if base_velocity is None else np.asarray(base_velocity, dtype=np.float64)
            v_world = ff[:2] + BASE_GAIN * e
            v = np.array([c * v_world[0] + s * v_world[1], -s * v_world[0] + c * v_world[1]])
            n = float(np.linalg.norm(v))
            if n > V_MAX:
                v *= V_MAX / n
            w = float(np.clip(ff[2] + YAW_GAIN * wrap_angle(base_goal[2] - b[2]), -W_MAX, W_MAX))
            twist = np.array([v[0], v[1], w])
        lift = self.robot.lift_target
        dlift = 0.0 if lift_goal is None else float(np.clip(lift_goal - lift, -DLIFT_MAX, DLIFT_MAX))
        arm = self.robot.arm_target
        if arm_goal is None and ee_goal is not None:
            values = np.concatenate([self._predict_base(b, twist), [lift + dlift], arm])
            arm_goal = self.kin.ik(values, ee_goal, active=ARX_ARM_JOINTS, iters=60)[0][4:]
        dq = np.zeros(6) if arm_goal is None else np.clip(np.asarray(arm_goal) - arm, -DQ_MAX, DQ_MAX)
        physical = np.concatenate([twist, [dlift], dq, [0.0]])
        a = ARX_LIFT.normalize(physical)
        a[10] = grip
        return np.clip(a, -1.0, 1.0)

    def track(self, info: dict, ee_goal, twist, grip: float) -> np.ndarray:
        """Normalized ``(11,)`` action that moves the TCP toward the world pose ``ee_goal`` (lift and arm by IK,
        solved for the base pose predicted after this step) while the base follows the physical body ``twist``
        ``(3,)``: the privileged tracking controller of the plan-execution test
        (:mod:`dt_gym.experiments.plan_execution`)."""
        self._info = info
        b, twist = self.base_pose, np.asarray(twist, dtype=np.float64)
        values = np.concatenate([self._predict_base(b, twist), [self.robot.lift_target], self.robot.arm_target])
        sol = self.kin.ik(values, ee_goal, active=("lift", *ARX_ARM_JOINTS), iters=60)[0]
        dlift = float(np.clip(sol[3] - self.robot.lift_target, -DLIFT_MAX, DLIFT_MAX))
        dq = np.clip(sol[4:] - self.robot.arm_target, -DQ_MAX, DQ_MAX)
        a = ARX_LIFT.normalize(np.concatenate([twist, [dlift], dq, [0.0]]))
        a[10] = grip
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def _predict_base(self, b: np.ndarray, twist: np.ndarray) -> np.ndarray:
        """Base pose after one step under a first-order velocity lag (the robot's, known to this expert)."""
        tau = self.env.realism.base_tau
        v0 = self.robot.base_twist_estimate
        # Mean of a first-order response over one period: v0 + k (u - v0), k = 1 - tau / dt (1 - e^(-dt / tau)).
        k = 1.0 if tau <= 0 else 1.0 - tau / DT * (1.0 - math.exp(-DT / tau))
        v = v0 + k * (twist - v0)
        c, s = math.cos(b[2] + 0.5 * v[2] * DT), math.sin(b[2] + 0.5 * v[2] * DT)
        return b + DT * np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])

    def arm_config_for(self, base_pose, lift: float, ee_goal) -> np.ndarray:
        """``(6,)`` arm joints that put the TCP at ``ee_goal`` from ``base_pose`` (IK from :data:`ARM_SEED`)."""
        values = np.concatenate([np.asarray(base_pose, dtype=np.float64), [lift], ARM_SEED])
        return self.kin.ik(values, ee_goal, active=ARX_ARM_JOINTS, iters=200)[0][4:]

    # ------------------------------------------------------------------ phase primitives
    def move(self, steps: int, phase: str, ee_from=None, ee_to=None, base_from=None, base_to=None, **kw):
        """Straight-line interpolation over ``steps`` of the TCP position (orientation of ``ee_to``) and/or of
        the base goal, yielding one command per step."""
        self.phase = phase
        for i in range(1, steps + 1):
            t = i / steps
            ee = None
            if ee_to is not None:
                ee = np.asarray(ee_to, dtype=np.float64).copy()
                if ee_from is not None:
                    ee[:3] = (1 - t) * np.asarray(ee_from[:3]) + t * ee[:3]
            goal, vel = None, None
            if base_to is not None and base_from is not None:
                d = np.asarray(base_to) - np.asarray(base_from)
                d[2] = wrap_angle(d[2])
                goal = np.asarray(base_from) + t * d
                vel = d / (steps * DT)
            elif base_to is not None:
                goal = base_to
            kw_base = {"base_goal": goal, "base_velocity": vel} if goal is not None else {}
            yield self.command(ee_goal=ee, **kw_base, **kw)

    def approach(self, base_goal, lift: float, arm_goal, max_steps: int = 80):
        """Drive the base to ``base_goal`` while the lift and arm go to ``lift`` / ``arm_goal`` (gripper open)."""
        yield from self.wait_until(lambda: self.posture_reached(base_goal, lift, arm_goal), max_steps, "approach",
                                   base_goal=base_goal, lift_goal=lift, arm_goal=arm_goal)

    def wait_until(self, done: Callable[[], bool], max_steps: int, phase: str, **kw):
        """Repeat the command ``kw`` until ``done()`` holds (checked before each step) or ``max_steps`` pass."""
        self.phase = phase
        for _ in range(max_steps):
            if done():
                return
            yield self.command(**kw)

    def posture_reached(self, base_goal, lift: float, arm_goal) -> bool:
        """Base at ``base_goal`` and the lift / arm targets at ``lift`` / ``arm_goal``, within tolerances."""
        tol = self._tolerances()
        return (self.base_reached(base_goal) and abs(self.robot.lift_target - lift) < tol["lift"]
                and float(np.abs(self.robot.arm_target - arm_goal).max()) < tol["arm"])

    def base_reached(self, goal) -> bool:
        """Whether the odometry estimate is at the world-frame base ``goal`` ``(3,)``, within tolerances."""
        b, tol = self.base_pose, self._tolerances()
        return bool(np.hypot(*(b[:2] - goal[:2])) < tol["xy"] and abs(wrap_angle(b[2] - goal[2])) < tol["yaw"])

    def _tolerances(self) -> dict[str, float]:
        # Wider than three steps' worth of action noise, so a noisy expert converges instead of stalling until
        # the phase times out (the clean expert uses the base values: 1 cm, 0.02 rad, 2 mm, 0.01 rad).
        k = 3.0 * self.noise.action_std
        return {"xy": 0.01 + k * V_MAX * DT, "yaw": 0.02 + k * W_MAX * DT, "lift": 0.002 + k * DLIFT_MAX,
                "arm": 0.01 + k * DQ_MAX}

    def waypoint_noise(self) -> np.ndarray:
        """``(3,)`` Gaussian offset for a Cartesian goal (zeros for a clean expert)."""
        if self.noise.waypoint_std <= 0:
            return np.zeros(3)
        return self.noise.waypoint_std * self.rng.standard_normal(3)

    def _perturbation_segment(self) -> list[np.ndarray]:
        """``perturb_steps`` smooth random actions: a linear blend between two random action vectors."""
        n, scale = self.noise.perturb_steps, self.noise.perturb_scale
        a0, a1 = (self.rng.uniform(-scale, scale, ARX_LIFT.action_dim) for _ in range(2))
        return [np.clip((1 - t) * a0 + t * a1, -1.0, 1.0) for t in np.linspace(0.0, 1.0, n)]


class PickPlaceExpert(WholeBodyExpert):
    """Approach the fruit, top-down grasp, lift, carry it sideways with the base, place it in the bowl."""

    REACH_X = 0.40  # m, fruit / bowl distance in front of the base during grasp and place
    LIFT = 0.30  # m, lift height for table work

    def script(self):
        task = self.env.task
        fruit = task.fruit_position() + self.waypoint_noise()
        bowl = task.bowl_position + self.waypoint_noise()
        R = topdown_rotation(0.0)
        grasp_z = fruit[2] + (0.0 if task.fruit.name == "pear" else 0.005)
        grasp = _pose([fruit[0], fruit[1], grasp_z], R)
        pre = _pose([fruit[0], fruit[1], grasp_z + 0.12], R)
        base_goal = np.array([fruit[0] - self.REACH_X, fruit[1] - ARM_Y, 0.0])
        q_pre = self.arm_config_for(base_goal, self.LIFT, pre)

        yield from self.approach(base_goal, self.LIFT, q_pre)
        yield from self.move(4, "pre_grasp", ee_to=pre)
        yield from self.move(10, "descend", ee_from=pre, ee_to=grasp)
        yield from self.move(3, "settle", ee_to=grasp)
        yield from self.move(6, "close", ee_to=grasp, grip=CLOSED)
        up = grasp.copy()
        up[2] += 0.12
        yield from self.move(8, "lift", ee_from=grasp, ee_to=up, grip=CLOSED)
        # Transport: the holonomic base carries the fruit sideways while the arm holds its joints.
        place_base = np.array([bowl[0] - self.REACH_X, bowl[1] - ARM_Y, 0.0])
        q_hold = self.robot.arm_target.copy()
        yield from self.wait_until(lambda: self.base_reached(place_base), 70, "transport",
                                   base_goal=place_base, lift_goal=self.LIFT, arm_goal=q_hold, grip=CLOSED)
        above = _pose([bowl[0], bowl[1], bowl[2] + 0.14], R)
        low = _pose([bowl[0], bowl[1], bowl[2] + 0.09], R)
        yield from self.move(6, "above_bowl", ee_to=above, grip=CLOSED)
        yield from self.move(5, "lower", ee_from=above, ee_to=low, grip=CLOSED)
        yield from self.move(6, "release", ee_to=low, grip=OPEN)
        yield from self.move(6, "retreat", ee_from=low, ee_to=above, grip=OPEN)
        yield from self.wait_until(lambda: bool(self._info.get("is_success")), 10, "wait", ee_goal=above)


class DrawerExpert(WholeBodyExpert):
    """Face the cabinet, grasp the handle horizontally, pull (open) or push (close) it with base and arm moving
    together along the drawer axis, release and back off."""

    REACH_X = 0.48  # m, handle distance in front of the base at grasp
    LIFT = 0.05  # m, lift height for the drawer (handle at 0.65 m)
    SPEED = 0.12  # m/s along the drawer axis

    def __init__(self, env, noise: ExpertNoise | None = None, seed: int | None = None):
        super().__init__(env, noise, seed)
        self.mode = "open" if env.task.name == "open_drawer" else "close"

    def script(self):
        cab = self.env.task.cabinet
        handle = cab.handle_pose()[:3] + self.waypoint_noise()
        n = cab.outward_normal()  # opening direction
        a = -n  # approach direction
        yaw = math.atan2(a[1], a[0])
        left = np.array([-a[1], a[0]])
        base_goal = np.concatenate([handle[:2] - self.REACH_X * a[:2] - ARM_Y * left, [yaw]])
        R = handle_rotation(a)
        grasp = _pose(handle, R)
        pre = _pose(handle + 0.10 * n, R)
        q_pre = self.arm_config_for(base_goal, self.LIFT, pre)

        yield from self.approach(base_goal, self.LIFT, q_pre)
        yield from self.move(4, "pre_grasp", ee_to=pre)
        yield from self.move(8, "reach", ee_from=pre, ee_to=grasp)
        yield from self.move(3, "settle", ee_to=grasp)
        yield from self.move(5, "close", ee_to=grasp, grip=CLOSED)
        opening = cab.opening
        target = self.env.task.target_opening if self.mode == "open" else 0.0
        dist = target - opening  # > 0 pulls out along n, < 0 pushes in
        steps = max(1, math.ceil(abs(dist) / (self.SPEED * DT)))
        b0 = self.base_pose.copy()
        b1 = b0.copy()
        b1[:2] += dist * n[:2]
        end = grasp.copy()
        end[:3] += dist * n
        yield from self.move(steps, "pull" if dist > 0 else "push", ee_from=grasp, ee_to=end, base_from=b0,
                             base_to=b1, grip=CLOSED)
        yield from self.move(3, "hold", ee_to=end, base_to=b1, grip=CLOSED)
        yield from self.move(4, "release", ee_to=end, base_to=b1, grip=OPEN)
        back = end.copy()
        back[:3] += 0.10 * n
        yield from self.move(6, "retreat", ee_from=end, ee_to=back, base_to=b1, grip=OPEN)


EXPERTS: dict[str, type[WholeBodyExpert]] = {
    "pick_place": PickPlaceExpert,
    "open_drawer": DrawerExpert,
    "close_drawer": DrawerExpert,
}


def make_expert(env, noise: ExpertNoise | None = None, seed: int | None = None) -> WholeBodyExpert:
    """The expert for ``env``'s task (``env`` may be wrapped; the unwrapped env is used)."""
    env = env.unwrapped
    if env.task is None or env.task.name not in EXPERTS:
        raise ValueError(f"make_expert: no expert for task {getattr(env.task, 'name', None)!r}")
    return EXPERTS[env.task.name](env, noise=noise, seed=seed)
