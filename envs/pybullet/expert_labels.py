"""State-only expert labels for the ARX LIFT tasks: the scripted expert's action at *any* state (DAgger / DART).

The experts of :mod:`dt_gym.envs.pybullet.experts` are phase machines that remember where they are in their
script; a policy's rollout visits states that script never reached. A :class:`StateLabeller` infers the phase
from the simulator state alone (object and handle poses, contacts, the finger joints, the robot's controller
targets) and returns the normalized action the expert would command there, through the expert's own per-step
controller (:meth:`~dt_gym.envs.pybullet.experts.WholeBodyExpert.command`: base P-control, damped-least-squares IK
on the predicted base pose). Straight-line moves become "one step of the expert's speed toward the phase's goal"
from the *commanded* TCP (forward kinematics of the controller targets, which is where the previous step's goal
put it), and the expert's fixed waits become conditions: the arm has caught up with its target, the fingers have
stopped moving.

A state no scripted recovery exists for (the fruit fell off the table or lies out of reach, it is stuck on the
gripper or still moving) raises :class:`LabelUnavailable` with a short ``reason``; a caller skips it and counts it,
nobody guesses.

Example:
    >>> # labeller = env.unwrapped.make_labeller(); a = labeller.label()   # (11,) float32, or LabelUnavailable
"""

from __future__ import annotations

import abc
import math

import numpy as np

from dt_gym.embodiment import ARX_LIFT
from dt_gym.envs.errors import LabelUnavailable
from dt_gym.envs.pybullet.experts import (
    ARM_Y,
    CLOSED,
    DT,
    OPEN,
    DrawerExpert,
    PickPlaceExpert,
    handle_rotation,
    make_expert,
    topdown_rotation,
)
from dt_gym.envs.pybullet.objects import BOWL_INNER_RADIUS, TABLE_SIZE
from dt_gym.envs.pybullet.urdf_builder import FINGER_STROKE
from dt_gym.geometry import matrix_to_quat

__all__ = ["LabelUnavailable", "StateLabeller", "PickPlaceLabeller", "DrawerLabeller", "LABELLERS", "make_labeller"]

SETTLED = 0.002  # m, arm tracking error (TCP at the measured vs the target joints) below which a wait ends
FINGERS_STILL = 0.002  # m/s, finger joint speed below which a closing or opening grip has finished
ALIGN = 0.02  # m, how far the commanded TCP may be off a grasp line and still continue along it


class StateLabeller(abc.ABC):
    """The expert's action at the env's current state, from that state alone.

    Args:
        env: the :class:`~dt_gym.envs.pybullet.env.ArxLiftEnv` (may be wrapped; the unwrapped env is read).

    Attributes:
        phase: the phase the latest :meth:`label` inferred (``"approach"``, ``"descend"``, ``"pull"``, ...);
            ``"done"`` once the task is finished and the gripper has backed off.
    """

    def __init__(self, env):
        self.env = env.unwrapped
        self.expert = make_expert(self.env)  # clean: only its per-step controller and IK are used
        self.phase = ""

    def label(self, obs: dict | None = None, info: dict | None = None) -> np.ndarray:
        """Normalized ``(11,)`` float32 action for the current state (``obs`` / ``info`` are not needed: the
        simulator is read directly). Raises :class:`LabelUnavailable`."""
        r = self.env.robot
        self.expert.observe({"base_pose": r.base_pose_estimate})
        a = self._label()
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    @abc.abstractmethod
    def _label(self) -> np.ndarray:
        """The phase inference and the command (sets :attr:`phase`)."""

    # ------------------------------------------------------------------ state readers
    @property
    def robot(self):
        return self.env.robot

    def commanded_tcp(self, pose: bool = False) -> np.ndarray:
        """``(3,)`` world TCP position (``(7,)`` pose with ``pose``) of the controller targets at the estimated
        base pose: where the last command's goal put the TCP."""
        r = self.robot
        values = np.concatenate([r.base_pose_estimate, [r.lift_target], r.arm_target])
        return self.expert.kin.fk(values)[:7 if pose else 3]

    def clear(self, goal) -> np.ndarray:
        """Move the TCP to ``goal`` keeping its current orientation (away from an object before the arm swings
        to its approach posture through joint space)."""
        self.phase = "clear"
        return self.expert.command(ee_goal=np.concatenate([goal, self.commanded_tcp(pose=True)[3:]]), grip=OPEN)

    def settled(self) -> bool:
        """Whether the TCP has come to rest at its target: the base has stopped and the (soft) arm has caught up
        (TCP at the measured vs at the target joints, both in the base frame, so odometry noise does not enter)."""
        r = self.robot
        target = self.expert.kin.fk(np.concatenate([np.zeros(3), [r.lift_target], r.arm_target]))[:3]
        return self.base_still() and bool(np.linalg.norm(target - r.ee_pose_base()[:3]) < SETTLED)

    def grip_closed(self) -> bool:
        """Whether the latest grip command was closing (finger target below half the stroke)."""
        return self.robot.finger_target < 0.5 * FINGER_STROKE

    def fingers_moving(self) -> bool:
        r = self.robot
        return max(abs(s[1]) for s in self.env.sim.p.getJointStates(r.id, r.finger_j)) > FINGERS_STILL

    def base_still(self) -> bool:
        """The base has (nearly) stopped: the expert's approach ends at its goal, a grasp line is only entered
        from rest."""
        return bool(np.hypot(*self.robot.base_twist_estimate[:2]) < 0.015)

    def finger_width(self) -> float:
        return self.robot.joint_states()[2]

    def grasped(self) -> bool:
        """Both fingers touch the task's grasp body (``info["grasped"]``)."""
        return bool(self.env.task.info()["grasped"])

    def hold(self, phase: str, grip: float) -> np.ndarray:
        self.phase = phase
        a = np.zeros(ARX_LIFT.action_dim)
        a[10] = grip
        return a

    def goto(self, phase: str, position, R, grip: float, **kw) -> np.ndarray:
        """One command toward the world TCP ``position`` with orientation ``R`` (base / lift: ``kw``)."""
        self.phase = phase
        return self.expert.command(ee_goal=_pose(position, R), grip=grip, **kw)


def _pose(position, R) -> np.ndarray:
    return np.concatenate([np.asarray(position, dtype=np.float64), matrix_to_quat(np.asarray(R))])


def _step_toward(current: np.ndarray, goal: np.ndarray, step: float) -> np.ndarray:
    """``current`` moved by at most ``step`` (m) toward ``goal``."""
    d = np.asarray(goal, dtype=np.float64) - current
    n = float(np.linalg.norm(d))
    return np.array(goal, dtype=np.float64) if n <= step else current + d * (step / n)


class PickPlaceLabeller(StateLabeller):
    """Phases from the fruit (on the table / held / in the bowl), the grip and the commanded TCP."""

    E = PickPlaceExpert
    DESCEND, LIFT_STEP, LOWER, RETREAT = 0.012, 0.015, 0.010, 0.05 / 6  # m per step: the expert's move speeds

    def _label(self) -> np.ndarray:
        env, task = self.env, self.env.task
        f, b = task.fruit_position(), task.bowl_position
        radius = task.fruit.radius
        rest = task.table_height + radius
        if f[2] < task.table_height - 0.02:
            raise LabelUnavailable("fruit_off_table", f"fruit at z = {f[2]:.3f} m, table top {task.table_height} m")
        grasp_z = (f[2] if abs(f[2] - rest) < 0.01 else rest) + (0.0 if task.fruit.name == "pear" else 0.005)
        pre_z, up_z = grasp_z + 0.12, grasp_z + 0.12
        R = topdown_rotation(0.0)
        c = self.commanded_tcp()
        closed, grasped = self.grip_closed(), self.grasped()
        over_bowl = np.hypot(*(f[:2] - b[:2])) < task.success_radius
        if over_bowl and (f[2] < b[2] + task.success_height or not closed):
            return self._release(c, b, R)
        touching = bool(self.robot.contacts(task.fruit_body))
        if not grasped:
            speed = float(np.linalg.norm(env.sim.p.getBaseVelocity(task.fruit_body)[0]))
            if speed > 0.05:
                raise LabelUnavailable("fruit_moving", f"fruit moves at {speed:.2f} m/s without a grasp")
            if f[2] > rest + 0.02:
                near_bowl = np.hypot(*(f[:2] - b[:2])) < BOWL_INNER_RADIUS + 0.02 + radius
                why = "fruit_on_gripper" if touching else "fruit_on_bowl_rim" if near_bowl else "fruit_off_surface"
                raise LabelUnavailable(why, f"fruit {f[2] - rest:.3f} m above the table top, not grasped")
            # the base stands REACH_X behind the fruit, its chassis clear of the table legs (the layout's range)
            if not -0.55 <= f[1] <= 0.55 or f[0] - self._table_edge() > 0.30:
                raise LabelUnavailable("fruit_out_of_reach", f"fruit at ({f[0]:.2f}, {f[1]:.2f})")
        if grasped and closed:
            return self._carry(c, b, R, grasp_z, up_z)
        return self._pick(c, f, R, closed, grasp_z, pre_z)

    def _table_edge(self) -> float:
        """World x of the table's near edge (the table body's base sits at its centre)."""
        x = self.env.sim.p.getBasePositionAndOrientation(self.env.task.table)[0][0]
        return x - TABLE_SIZE[0] / 2

    def _release(self, c, b, R) -> np.ndarray:
        """Fruit in (or dropping into) the bowl: open, wait for the fingers, back up, done."""
        above_z = b[2] + 0.14
        if self.grip_closed():
            return self.goto("release", c, R, OPEN)
        task = self.env.task
        fruit_speed = float(np.linalg.norm(self.env.sim.p.getBaseVelocity(task.fruit_body)[0]))
        if self.fingers_moving() or fruit_speed > 0.005:
            return self.goto("release", c, R, OPEN)  # back up only once the fruit has come to rest
        if c[2] < above_z - 0.003:
            return self.goto("retreat", _step_toward(c, [c[0], c[1], above_z], self.RETREAT), R, OPEN)
        return self.hold("done", OPEN)

    def _carry(self, c, b, R, grasp_z, up_z) -> np.ndarray:
        """Fruit held: finish closing, lift, carry with the base, settle above the bowl, lower, release."""
        e = self.expert
        above = np.array([b[0], b[1], b[2] + 0.14])
        low_z = b[2] + 0.09
        off = float(np.hypot(*(c[:2] - b[:2])))
        if off < 0.01 and c[2] <= low_z + 0.002:
            return self.goto("release", c, R, OPEN)
        place_base = np.array([b[0] - self.E.REACH_X, b[1] - ARM_Y, 0.0])
        if (off < 0.01 and c[2] < above[2] + 0.003) or (c[2] >= above[2] - 0.003 and e.base_reached(place_base)):
            if c[2] > above[2] + 0.003 or (c[2] >= above[2] - 0.003 and (off > 0.003 or not self.settled())):
                return self.goto("above_bowl", above, R, CLOSED)
            return self.goto("lower", [b[0], b[1], max(low_z, c[2] - self.LOWER)], R, CLOSED)
        if c[2] >= up_z - 0.003:
            self.phase = "transport"
            return e.command(base_goal=place_base, lift_goal=self.E.LIFT, arm_goal=self.robot.arm_target, grip=CLOSED)
        if c[2] < grasp_z + 0.01 and self.fingers_moving():
            return self.goto("close", c, R, CLOSED)
        return self.goto("lift", [c[0], c[1], min(up_z, c[2] + self.LIFT_STEP)], R, CLOSED)

    def _pick(self, c, f, R, closed, grasp_z, pre_z) -> np.ndarray:
        """Fruit on the table, not held: approach, pre-grasp, descend, settle, close; a missed grasp opens and
        backs up."""
        e = self.expert
        off = float(np.hypot(*(c[:2] - f[:2])))
        at_grasp = off < 0.015 and c[2] < grasp_z + 0.015
        if closed:
            if at_grasp and self.fingers_moving():
                return self.goto("close", c, R, CLOSED)
            return self.goto("open", [c[0], c[1], min(max(c[2], pre_z), c[2] + self.LIFT_STEP)], R, OPEN)
        if self.finger_width() < 2 * FINGER_STROKE - 0.01 and c[2] < pre_z - 0.02:
            if self.fingers_moving():  # let the fingers open before going near the fruit again
                return self.goto("open", c, R, OPEN)
            return self.clear([c[0], c[1], min(pre_z, c[2] + self.LIFT_STEP)])  # blocked: up, away from it
        base_goal = np.array([f[0] - self.E.REACH_X, f[1] - ARM_Y, 0.0])
        q_pre = e.arm_config_for(base_goal, self.E.LIFT, _pose([f[0], f[1], pre_z], R))
        pre = np.array([f[0], f[1], pre_z])
        on_line = off < ALIGN and grasp_z - 0.005 <= c[2] <= pre_z + 0.01
        started = e.posture_reached(base_goal, self.E.LIFT, q_pre) or (on_line and (
            off < 0.003 or e.base_reached(base_goal) or c[2] < pre_z - 0.005 or self.base_still()))
        if on_line and started:
            if c[2] <= grasp_z + 0.002:
                return self.goto("close" if self.settled() else "settle", [f[0], f[1], grasp_z], R,
                                 CLOSED if self.settled() else OPEN)
            if off > 0.003 or (c[2] >= pre_z - 0.002 and not self.settled()):
                return self.goto("pre_grasp", [f[0], f[1], max(c[2], grasp_z)] if c[2] < pre_z - 0.005 else pre,
                                 R, OPEN)
            return self.goto("descend", [f[0], f[1], max(grasp_z, c[2] - self.DESCEND)], R, OPEN)
        if started:
            return self.goto("pre_grasp", pre, R, OPEN)
        if off < 0.08 and c[2] < grasp_z + 0.06:  # fingers beside the fruit: up before swinging the arm
            return self.clear([c[0], c[1], min(pre_z, c[2] + self.LIFT_STEP)])
        self.phase = "approach"
        return e.command(base_goal=base_goal, lift_goal=self.E.LIFT, arm_goal=q_pre, grip=OPEN)


class DrawerLabeller(StateLabeller):
    """Phases from the drawer opening, the handle grasp, the grip and the commanded TCP relative to the handle."""

    E = DrawerExpert
    REACH, RETREAT = 0.10 / 8, 0.10 / 6  # m per step: the expert's reach and retreat speeds

    def __init__(self, env):
        super().__init__(env)
        self.mode = "open" if self.env.task.name == "open_drawer" else "close"

    def _label(self) -> np.ndarray:
        cab = self.env.task.cabinet
        h = cab.handle_pose()[:3]
        n = cab.outward_normal()
        a = -n
        left = np.array([-a[1], a[0], 0.0])
        yaw = math.atan2(a[1], a[0])
        R = handle_rotation(a)
        offset = self.E.REACH_X * a[:2] + ARM_Y * left[:2]  # TCP minus base position at the expert's grasp
        opening = cab.opening
        target = self.env.task.target_opening if self.mode == "open" else 0.0
        c = self.commanded_tcp()
        rel = c - h
        s, lat, vert = float(rel @ n), float(rel @ left), float(rel[2])
        closed = self.grip_closed()
        done = opening >= target - 0.01 if self.mode == "open" else opening <= 0.005
        base_goal = np.concatenate([h[:2] - offset, [yaw]])
        if done:
            return self._finish(c, n, s, R, closed, base_goal)
        if closed and self.grasped():
            if s < 0.015 and self.fingers_moving():
                return self.goto("close", c, R, CLOSED)
            # the commanded opening: where the TCP target puts the handle; move it one expert step toward target
            remaining = target - (opening + s)
            step = float(np.clip(remaining, -self.E.SPEED * DT, self.E.SPEED * DT))
            goal = c + step * n
            moving = abs(remaining) > 1e-3
            self.phase = ("pull" if remaining > 0 else "push") if moving else "hold"
            ff = np.concatenate([math.copysign(self.E.SPEED, step) * n[:2], [0.0]]) if moving else None
            return self.expert.command(ee_goal=_pose(goal, R), base_goal=np.concatenate([goal[:2] - offset, [yaw]]),
                                       base_velocity=ff, grip=CLOSED)
        on_line = abs(lat) < ALIGN and abs(vert) < ALIGN and -0.01 < s < 0.10 + ALIGN
        if closed:
            if on_line and s < 0.015 and self.fingers_moving():
                return self.goto("close", c, R, CLOSED)
            return self.goto("open", c + min(self.RETREAT, max(0.0, 0.10 - s)) * n, R, OPEN)  # lost the handle
        if self.finger_width() < 2 * FINGER_STROKE - 0.01 and s < 0.10:
            if self.fingers_moving():
                return self.goto("open", c, R, OPEN)
            return self.clear(c + self.RETREAT * n)  # blocked fingers: back off the drawer front until they open
        e = self.expert
        pre = h + 0.10 * n
        q_pre = e.arm_config_for(base_goal, self.E.LIFT, _pose(pre, R))
        started = e.posture_reached(base_goal, self.E.LIFT, q_pre) or (on_line and (
            max(abs(lat), abs(vert), abs(s - 0.10)) < 0.003 or e.base_reached(base_goal) or s < 0.10 - 0.005
            or self.base_still()))
        if on_line and started:
            if s <= 0.002:
                ok = self.settled()
                return self.goto("close" if ok else "settle", h, R, CLOSED if ok else OPEN)
            if max(abs(lat), abs(vert)) > 0.003 or (s >= 0.10 - 0.002 and not self.settled()):
                return self.goto("pre_grasp", pre if s >= 0.10 - 0.005 else h + s * n, R, OPEN)
            return self.goto("reach", h + max(0.0, s - self.REACH) * n, R, OPEN)
        if started:
            return self.goto("pre_grasp", pre, R, OPEN)
        if s < 0.08 and abs(lat) < 0.15 and abs(vert) < 0.06:  # at the drawer front: back out before swinging
            return self.clear(c + self.RETREAT * n)
        self.phase = "approach"
        return e.command(base_goal=base_goal, lift_goal=self.E.LIFT, arm_goal=q_pre, grip=OPEN)

    def _finish(self, c, n, s, R, closed, base_goal) -> np.ndarray:
        """Drawer at its target: stop, open the grip, back off 10 cm along the drawer axis, done."""
        cab = self.env.task.cabinet
        moving = abs(self.env.sim.p.getJointState(cab.id, cab.drawer_joint)[1]) > 0.02
        if closed and self.grasped() and (moving or not self.base_still()):  # let drawer and base stop first
            return self.goto("hold", c, R, CLOSED, base_goal=base_goal)
        if closed or self.fingers_moving():
            return self.goto("release", c, R, OPEN, base_goal=base_goal)
        if s < 0.10 - 0.003:
            return self.goto("retreat", c + min(self.RETREAT, 0.10 - s) * n, R, OPEN, base_goal=base_goal)
        return self.hold("done", OPEN)


LABELLERS: dict[str, type[StateLabeller]] = {
    "pick_place": PickPlaceLabeller,
    "open_drawer": DrawerLabeller,
    "close_drawer": DrawerLabeller,
}


def make_labeller(env) -> StateLabeller:
    """The state-only labeller of ``env``'s task (``env`` may be wrapped)."""
    env = env.unwrapped
    if env.task is None or env.task.name not in LABELLERS:
        raise ValueError(f"make_labeller: no labeller for task {getattr(env.task, 'name', None)!r}")
    return LABELLERS[env.task.name](env)
