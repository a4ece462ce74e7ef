"""The ARX LIFT analogue robot in PyBullet: loads the generated URDF, turns physical whole-body commands into
motor targets with the actuation realism knobs, and reads proprioception and noisy odometry.

Base: the URDF's virtual ``base_x`` / ``base_y`` / ``base_yaw`` joints are position-controlled toward the
integral of the (lagged, slipping) commanded body twist, every 1/240 s. The base therefore takes part in the
dynamics (it carries grasped objects by friction, pushes the drawer and is stopped by obstacles) instead of
being teleported. When something blocks it, the integrated command is held within a small lead of the measured
pose (anti-windup), so it does not run ahead and snap the base forward once the obstacle is gone.

Realism knobs (:class:`RealismConfig`, on by default): first-order base-velocity lag, multiplicative wheel
slip, soft arm PD tracking, noisy odometry filtered by
:class:`dt_gym.envs.pybullet.odometry.PlanarOdometryFilter`, and the drawer friction range the tasks draw from.
With them on, an action chunk no longer maps onto an EE trajectory by pure kinematics, which is what gives the
trajectory world model something to learn.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np
import pybullet

from dt_gym.config_checks import check_numbers
from dt_gym.embodiment import ARX_ARM_JOINTS, ARX_LIFT
from dt_gym.envs.pybullet.client import CameraSpec, SimClient
from dt_gym.envs.pybullet.odometry import OdometryFilterConfig, PlanarOdometryFilter
from dt_gym.envs.pybullet.urdf_builder import FINGER_STROKE, LIFT_RANGE
from dt_gym.geometry import pose_compose, pose_inverse

__all__ = ["RealismConfig", "ArxLiftRobot", "BASE_JOINTS", "FINGER_JOINTS", "HEAD_CAMERA", "WRIST_CAMERA"]

BASE_JOINTS = ("base_x", "base_y", "base_yaw")
FINGER_JOINTS = ("finger_left_joint", "finger_right_joint")
HEAD_CAMERA = CameraSpec(fov_deg=70.0)
WRIST_CAMERA = CameraSpec(fov_deg=80.0, near=0.01)

_ARM_FORCES = (60.0, 60.0, 60.0, 30.0, 20.0, 20.0)  # N*m, arm motor force limits
_GRIP_FORCE = 40.0  # N per finger: enough to carry a fruit through 0.2 m/s sideways base motion
_STIFF_GAIN = 0.3  # PyBullet positionGain of the stiff (ideal) actuators: base virtual joints, lift


@dataclass
class RealismConfig:
    """Actuation and sensing imperfections (the defaults are the shipped "realism on" setting)."""

    base_tau: float = 0.25  # s, first-order lag of the base velocity behind the command (0: none)
    wheel_slip: float = 0.05  # std of the multiplicative twist noise, drawn once per control step (0: none)
    arm_gain: float = 0.05  # positionGain of the arm joints' PD (0.3: stiff, tracks in one step)
    odom_pose_std: float = 0.003  # m, std of the white noise on the raw x / y base-pose measurement
    odom_yaw_std: float = 0.003  # rad, std of the white noise on the raw yaw measurement
    drawer_friction_min: float = 3.0  # N, lower end of the randomised drawer friction
    drawer_friction_max: float = 10.0  # N, upper end of the randomised drawer friction

    def __post_init__(self):
        check_numbers(self)  # every number finite (a NaN passes comparisons), ints ints
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"RealismConfig.{f.name} must be a finite number >= 0, got {v!r}")
        if not 0 < self.arm_gain <= 1:
            raise ValueError(f"RealismConfig.arm_gain must be in (0, 1], got {self.arm_gain}")
        if self.drawer_friction_min > self.drawer_friction_max:
            raise ValueError("RealismConfig: drawer_friction_min must be <= drawer_friction_max")

    @classmethod
    def off(cls) -> RealismConfig:
        """Ideal actuation and sensing: no lag, no slip, stiff arm, exact odometry, fixed drawer friction."""
        return cls(base_tau=0.0, wheel_slip=0.0, arm_gain=_STIFF_GAIN, odom_pose_std=0.0, odom_yaw_std=0.0,
                   drawer_friction_min=6.0, drawer_friction_max=6.0)

    @classmethod
    def from_kwarg(cls, value) -> RealismConfig:
        """Build from an env kwarg: ``None`` / ``"on"`` (defaults), ``"off"``, or a dict of field overrides."""
        if value is None or value == "on":
            return cls()
        if value == "off":
            return cls.off()
        if isinstance(value, dict):
            unknown = set(value) - {f.name for f in fields(cls)}
            if unknown:
                raise ValueError(f"realism: unknown keys {sorted(unknown)}; known: {[f.name for f in fields(cls)]}")
            return cls(**value)
        raise TypeError(f"realism must be None, 'on', 'off' or a dict, got {value!r}")

    def to_dict(self) -> dict:
        return asdict(self)


class ArxLiftRobot:
    """The robot body plus its low-level controller state.

    Args:
        sim: the physics client; the URDF is loaded into it immediately (name ``"robot"``).
        realism: actuation / sensing knobs.
        control_substeps: physics steps per control step (24 at 240 Hz physics and 10 Hz control).

    Controller state (saved with every snapshot): ``base_command`` ``(3,)`` integrated command pose
    ``(x, y, yaw)`` in the world frame (yaw continuous), ``base_velocity`` ``(3,)`` lagged body twist,
    ``lift_target``, ``arm_target`` ``(6,)``, ``finger_target`` (per finger, m), ``last_twist`` ``(3,)``
    the body twist commanded by the last action, and the odometry filter.
    """

    MAX_LEAD_XY = 0.02  # m: anti-windup, the integrated command may lead the measured base by at most this
    MAX_LEAD_YAW = 0.05  # rad: the same for yaw

    def __init__(self, sim: SimClient, realism: RealismConfig, control_substeps: int = ARX_LIFT.base_substeps):
        self.sim = sim
        self.realism = realism
        self.substeps = int(control_substeps)
        self.dt = sim.timestep
        path = ARX_LIFT.urdf_path()
        p = sim.p
        self.id = sim.add_body("robot", p.loadURDF(str(path), useFixedBase=True,
                                                   flags=pybullet.URDF_USE_INERTIA_FROM_FILE))
        self.joint_index: dict[str, int] = {}
        self.link_index: dict[str, int] = {}
        for j in range(p.getNumJoints(self.id)):
            info = p.getJointInfo(self.id, j)
            self.joint_index[info[1].decode()] = j
            self.link_index[info[12].decode()] = j
        self.base_j = [self.joint_index[n] for n in BASE_JOINTS]
        self.lift_j = self.joint_index["lift"]
        self.arm_j = [self.joint_index[n] for n in ARX_ARM_JOINTS]
        self.finger_j = [self.joint_index[n] for n in FINGER_JOINTS]
        self.ee_link = self.link_index[ARX_LIFT.ee_frame]
        self.base_link = self.link_index["base_link"]
        self.finger_links = set(self.finger_j)  # link index == joint index in PyBullet
        self.arm_lower = np.array([p.getJointInfo(self.id, j)[8] for j in self.arm_j])
        self.arm_upper = np.array([p.getJointInfo(self.id, j)[9] for j in self.arm_j])
        for j in self.finger_j:
            # High friction with an anchor keeps a grasped fruit from sliding out during base transport.
            p.changeDynamics(self.id, j, lateralFriction=2.0, spinningFriction=0.01, rollingFriction=1e-4,
                             frictionAnchor=True)
        self.odometry = PlanarOdometryFilter(OdometryFilterConfig(
            dt=self.substeps * self.dt,
            pose_std=max(realism.odom_pose_std, 1e-4), yaw_std=max(realism.odom_yaw_std, 1e-4)))
        self.base_pose_measured = np.zeros(3)  # the latest raw (noisy) odometry measurement, yaw continuous
        sim.register_state("robot", self.get_state, self.set_state)
        self.reset((0.0, 0.0, 0.0), 0.0, np.zeros(6), FINGER_STROKE)

    # ------------------------------------------------------------------ reset and control
    def reset(self, base_pose, lift: float, arm, finger: float, rng: np.random.Generator | None = None) -> None:
        """Teleport the joints (episode start only) and make the controller hold that configuration.

        Args:
            base_pose: ``(3,)`` world ``(x, y, yaw)``.
            lift: lift height (m). arm: ``(6,)`` joint angles (rad). finger: per-finger opening (m).
            rng: noise source for the first odometry measurement (``None``: exact).
        """
        p, r = self.sim.p, self.id
        arm = np.asarray(arm, dtype=np.float64)
        for j, v in zip(self.base_j, base_pose):
            p.resetJointState(r, j, float(v))
        p.resetJointState(r, self.lift_j, float(lift))
        for j, v in zip(self.arm_j, arm):
            p.resetJointState(r, j, float(v))
        for j in self.finger_j:
            p.resetJointState(r, j, float(finger))
        self.base_command = np.asarray(base_pose, dtype=np.float64).copy()
        self.base_velocity = np.zeros(3)
        self.last_twist = np.zeros(3)
        self.lift_target = float(lift)
        self.arm_target = arm.copy()
        self.finger_target = float(finger)
        self._send_joint_targets()
        self._send_base_target(np.zeros(3))
        self.odometry.reset(self._measure_base(rng))

    def hold(self, steps: int) -> None:
        """Let the physics settle for ``steps`` physics steps while holding every target."""
        self._send_joint_targets()
        for _ in range(steps):
            self._send_base_target(np.zeros(3))
            self.sim.step()

    def apply(self, command: np.ndarray, rng: np.random.Generator) -> None:
        """Execute one control step of the physical command ``(11,)`` (ARX_LIFT.denormalize of an action).

        ``[vx, vy, wz]`` body twist (m/s, rad/s), ``d_lift`` (m), ``dq1..dq6`` (rad), finger opening (m, total).
        Lift and arm targets saturate at the joint limits (the hardware's range), then the physics runs
        ``control_substeps`` steps and the odometry filter is updated.
        """
        cfg = self.realism
        twist = np.asarray(command[:3], dtype=np.float64)
        actual = twist * (1.0 + cfg.wheel_slip * rng.standard_normal(3)) if cfg.wheel_slip > 0 else twist.copy()
        self.lift_target = float(np.clip(self.lift_target + command[3], *LIFT_RANGE))
        self.arm_target = np.clip(self.arm_target + command[4:10], self.arm_lower, self.arm_upper)
        self.finger_target = float(np.clip(0.5 * command[10], 0.0, FINGER_STROKE))
        self.last_twist = twist.copy()
        alpha = 1.0 if cfg.base_tau <= 0 else 1.0 - math.exp(-self.dt / cfg.base_tau)
        self._send_joint_targets()
        p, r = self.sim.p, self.id
        for _ in range(self.substeps):
            self.base_velocity += alpha * (actual - self.base_velocity)
            vx, vy, wz = self.base_velocity
            c, s = math.cos(self.base_command[2]), math.sin(self.base_command[2])
            v_world = np.array([c * vx - s * vy, s * vx + c * vy, wz])
            self.base_command = self.base_command + v_world * self.dt
            # Anti-windup: a blocked base must not let the integrated command run away (notes section 5 (b)).
            measured = np.array([st[0] for st in p.getJointStates(r, self.base_j)])
            lead = self.base_command - measured
            n = float(np.hypot(lead[0], lead[1]))
            if n > self.MAX_LEAD_XY:
                self.base_command[:2] = measured[:2] + lead[:2] * (self.MAX_LEAD_XY / n)
            if abs(lead[2]) > self.MAX_LEAD_YAW:
                self.base_command[2] = measured[2] + math.copysign(self.MAX_LEAD_YAW, lead[2])
            self._send_base_target(v_world)
            self.sim.step()
        self.odometry.step(self._measure_base(rng), twist)

    def _send_base_target(self, v_world: np.ndarray) -> None:
        self.sim.p.setJointMotorControlArray(
            self.id, self.base_j, pybullet.POSITION_CONTROL, targetPositions=list(self.base_command),
            targetVelocities=list(v_world), forces=[1000.0] * 3, positionGains=[_STIFF_GAIN] * 3,
            velocityGains=[1.0] * 3)

    def _send_joint_targets(self) -> None:
        p, r = self.sim.p, self.id
        p.setJointMotorControl2(r, self.lift_j, pybullet.POSITION_CONTROL, targetPosition=self.lift_target,
                                force=2000.0, positionGain=_STIFF_GAIN, velocityGain=1.0)
        p.setJointMotorControlArray(r, self.arm_j, pybullet.POSITION_CONTROL, targetPositions=list(self.arm_target),
                                    forces=list(_ARM_FORCES), positionGains=[self.realism.arm_gain] * 6,
                                    velocityGains=[1.0] * 6)
        p.setJointMotorControlArray(r, self.finger_j, pybullet.POSITION_CONTROL,
                                    targetPositions=[self.finger_target] * 2, forces=[_GRIP_FORCE] * 2,
                                    positionGains=[0.2, 0.2])

    # ------------------------------------------------------------------ sensing
    def _measure_base(self, rng: np.random.Generator | None) -> np.ndarray:
        z = self.base_pose_true()
        cfg = self.realism
        if rng is not None and (cfg.odom_pose_std > 0 or cfg.odom_yaw_std > 0):
            z = z + rng.standard_normal(3) * np.array([cfg.odom_pose_std, cfg.odom_pose_std, cfg.odom_yaw_std])
        self.base_pose_measured = z
        return z

    def base_pose_true(self) -> np.ndarray:
        """``(3,)`` ground-truth world ``(x, y, yaw)`` from the virtual joints (yaw continuous)."""
        return np.array([st[0] for st in self.sim.p.getJointStates(self.id, self.base_j)])

    @property
    def base_pose_estimate(self) -> np.ndarray:
        """``(3,)`` odometry estimate ``(x, y, yaw)``, yaw in ``[-pi, pi)``."""
        return self.odometry.pose

    @property
    def base_twist_estimate(self) -> np.ndarray:
        """``(3,)`` estimated body twist ``(vx, vy, wz)``."""
        return self.odometry.body_twist

    def joint_states(self) -> tuple[np.ndarray, np.ndarray, float]:
        """``(q (7,), dq (7,), gripper_width)``: lift + arm positions and velocities, total finger opening."""
        sts = self.sim.p.getJointStates(self.id, [self.lift_j, *self.arm_j, *self.finger_j])
        q = np.array([s[0] for s in sts[:7]])
        dq = np.array([s[1] for s in sts[:7]])
        return q, dq, float(sts[7][0] + sts[8][0])

    def ee_pose_base(self) -> np.ndarray:
        """``(7,)`` TCP pose in the (true) base frame, quaternion with ``w >= 0``.

        Equal to Pinocchio FK of (lift, joint1..6) with the base joints at 0 (tests check < 1e-6 m).
        """
        base = self.sim.link_pose(self.id, self.base_link)
        ee = self.sim.link_pose(self.id, self.ee_link)
        rel = pose_compose(pose_inverse(base), ee)
        return rel if rel[3] >= 0 else np.concatenate([rel[:3], -rel[3:]])

    def ee_pose_world(self) -> np.ndarray:
        """``(7,)`` TCP pose in the world frame."""
        return self.sim.link_pose(self.id, self.ee_link)

    def proprio(self) -> np.ndarray:
        """``(25,)`` float64 state in ``ARX_LIFT.state_names`` order (base twist from the odometry filter)."""
        q, dq, width = self.joint_states()
        return np.concatenate([q, [width], dq, self.base_twist_estimate, self.ee_pose_base()])

    def contacts(self, body: int) -> list[tuple[int, int]]:
        """``(robot link, other link)`` pairs of current contact points with ``body``."""
        return [(c[3], c[4]) for c in self.sim.p.getContactPoints(bodyA=self.id, bodyB=body)]

    # ------------------------------------------------------------------ cameras
    def head_image(self, size: int) -> np.ndarray:
        return self.sim.render_link_camera(self.id, self.link_index["head_camera_link"], size, size, HEAD_CAMERA)

    def wrist_image(self, size: int) -> np.ndarray:
        return self.sim.render_link_camera(self.id, self.link_index["wrist_camera_link"], size, size, WRIST_CAMERA)

    # ------------------------------------------------------------------ snapshots
    def get_state(self) -> dict:
        return {
            "base_command": self.base_command.copy(), "base_velocity": self.base_velocity.copy(),
            "last_twist": self.last_twist.copy(), "lift_target": self.lift_target,
            "arm_target": self.arm_target.copy(), "finger_target": self.finger_target,
            "odometry": self.odometry.get_state(), "base_pose_measured": self.base_pose_measured.copy(),
        }

    def set_state(self, state: dict) -> None:
        self.base_command = state["base_command"].copy()
        self.base_velocity = state["base_velocity"].copy()
        self.last_twist = state["last_twist"].copy()
        self.lift_target = float(state["lift_target"])
        self.arm_target = state["arm_target"].copy()
        self.finger_target = float(state["finger_target"])
        self.odometry.set_state(state["odometry"])
        self.base_pose_measured = state["base_pose_measured"].copy()
