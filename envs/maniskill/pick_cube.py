"""ManiSkill 3's own ``PickCube-v1`` (Panda arm, one camera) in dt_gym's conventions: the bring-your-own-env proof.

dt_gym did not write this env. It is adapted the way a user adapts theirs:

* :func:`panda_embodiment` describes the Panda with a user-defined :class:`~dt_gym.embodiment.Embodiment`
  (fixed base, ManiSkill's URDF and TCP frame, one ``base_camera`` view) for two real action layouts:
  ``pd_joint_delta_pos`` (7 joint deltas + gripper) and ``pd_ee_delta_pose`` (EE translation and rotation
  deltas in the root frame + gripper);
* :func:`make_pick_cube` wraps ``gym.make("PickCube-v1", ...)`` in :class:`~dt_gym.envs.foreign.ForeignEnvAdapter`
  (views, the 29-D state from ManiSkill's own fields with the TCP pose by Pinocchio FK, success from its info);
* :class:`PickCubeExpert` is a privileged scripted expert (Pinocchio IK on the same URDF) that works for both
  layouts, with dt_gym's :class:`~dt_gym.experts.ExpertNoise` for Stage II trials;
* :class:`PickCubeLabeller` is that expert's action at *any* state, from the state alone (DART / DAgger labels:
  the adapter's ``make_labeller()``): holding the cube -> carry it to the goal; fingers closed on nothing (a missed
  grasp) or half-closed away from the cube -> open and rise to the approach point 8 cm above the cube; the TCP at
  the grasp point -> close; open within ``ALIGN`` of the cube's vertical -> descend; otherwise -> the approach
  point. A cube off the table or out of reach raises :class:`~dt_gym.envs.errors.LabelUnavailable`;
* :func:`cube_state` is the privileged object state (the adapter's ``privileged_state()``, ``CUBE_STATE_NAMES``):
  the cube's position in the base frame and ``cos / sin`` of four times its yaw (a cube and a parallel gripper are
  symmetric under quarter turns, so only the yaw modulo 90 degrees is defined).

Registered as ``dt_gym/PickCube-JointDelta-v0`` and ``dt_gym/PickCube-EEDelta-v0`` (needs ``mani_skill``).
"""

from __future__ import annotations

import numpy as np

from dt_gym.embodiment import Embodiment
from dt_gym.envs.errors import LabelUnavailable
from dt_gym.experts import ExpertNoise, ScriptedExpert
from dt_gym.geometry import matrix_to_quat, pose_compose, pose_inverse, quat_angle, quat_mul, quat_to_matrix

__all__ = ["panda_embodiment", "make_pick_cube", "PickCubeExpert", "PickCubeLabeller", "cube_state", "cube_yaw",
           "CUBE_STATE_NAMES", "CONTROL_MODES", "PANDA_ARM_JOINTS"]

PANDA_ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
_FINGERS = ("panda_finger_joint1", "panda_finger_joint2")
CONTROL_MODES = {"joint_delta": "pd_joint_delta_pos", "ee_delta": "pd_ee_delta_pose"}
_JOINTS = (*PANDA_ARM_JOINTS, *_FINGERS)
_STATE = (*(f"qpos_{j}" for j in _JOINTS), *(f"qvel_{j}" for j in _JOINTS), "tcp_x", "tcp_y", "tcp_z", "tcp_qw",
          "tcp_qx", "tcp_qy", "tcp_qz", "goal_x", "goal_y", "goal_z", "is_grasped")
_PHASES = ("above", "down", "close", "carry", "hold")
_LIMITS = {"above": 60, "down": 40, "close": 6, "carry": 80, "hold": 8}  # steps per phase at most
CUBE_STATE_NAMES = ("cube_x", "cube_y", "cube_z", "cube_cos4yaw", "cube_sin4yaw")  # cube_state()'s entries
_GRIP = (0.025, 0.015)  # ManiSkill's gripper: normalized [-1, 1] -> finger target [-0.01, 0.04] m (scale, offset)


def panda_embodiment(layout: str = "joint_delta") -> Embodiment:
    """The Panda of ManiSkill's PickCube for ``layout`` ``"joint_delta"`` or ``"ee_delta"`` (module docstring)."""
    if layout not in CONTROL_MODES:
        raise ValueError(f"panda_embodiment: layout must be one of {sorted(CONTROL_MODES)}, got {layout!r}")
    common = dict(base_model="fixed", base_action=(), state_names=_STATE,
                  joint_state=tuple((j, i) for i, j in enumerate(_JOINTS)),
                  ee_state=tuple(range(18, 25)), control_dt=0.05, base_substeps=1,
                  urdf="pkg:mani_skill/assets/robots/panda/panda_v2.urdf", ee_frame="panda_hand_tcp",
                  base_frame="panda_link0", image_keys=("base_camera",))
    if layout == "joint_delta":  # pd_joint_delta_pos: +-0.1 rad per step
        return Embodiment(name="panda_joint_delta", action_names=(*(f"d{j}" for j in PANDA_ARM_JOINTS), "gripper"),
                          action_scale=(0.1,) * 7 + (_GRIP[0],), action_offset=(0.0,) * 7 + (_GRIP[1],),
                          joint_delta_action=tuple((j, i) for i, j in enumerate(PANDA_ARM_JOINTS)),
                          gripper_action=(7,), **common)
    # pd_ee_delta_pose: +-0.1 m and +-0.1 rad per step, translation in the root frame; measured: a positive
    # rotation command turns the TCP the negative way about that root axis (hence the -0.1 rotation scales)
    return Embodiment(name="panda_ee_delta", action_names=("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"),
                      action_scale=(0.1,) * 3 + (-0.1,) * 3 + (_GRIP[0],), action_offset=(0.0,) * 6 + (_GRIP[1],),
                      joint_delta_action=(), ee_delta_action=tuple(range(6)), ee_delta_frame="base",
                      gripper_action=(6,), **common)


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy()[0] if hasattr(x, "detach") else np.asarray(x)


def make_pick_cube(layout: str = "joint_delta", image_size: int = 64, max_episode_steps: int = 100,
                   obs_mode: str = "rgb"):
    """``PickCube-v1`` with the ``layout``'s controller, in dt_gym's conventions (a ForeignEnvAdapter)."""
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401  (registers ManiSkill's ids)

    from dt_gym.envs.foreign import ForeignEnvAdapter, lookup, to_numpy

    emb = panda_embodiment(layout)
    if obs_mode not in ("rgb", "state"):
        raise ValueError(f"make_pick_cube: obs_mode must be 'rgb' or 'state', got {obs_mode!r}")
    # "state": no rendering (fast experts and tests); the view is then black, the state is the same
    env = gym.make("PickCube-v1", obs_mode="rgb" if obs_mode == "rgb" else "state_dict",
                   control_mode=CONTROL_MODES[layout],
                   sensor_configs={"width": image_size, "height": image_size}, max_episode_steps=max_episode_steps,
                   render_mode="rgb_array")
    root = _np(env.unwrapped.agent.robot.pose.raw_pose).astype(np.float64)  # fixed base pose in the world

    def goal_in_base(raw):
        return pose_compose(pose_inverse(root), np.concatenate([to_numpy(lookup(raw, "extra/goal_pos")),
                                                                [1.0, 0.0, 0.0, 0.0]]))[:3]

    views = {"base_camera": "sensor_data/base_camera/rgb"} if obs_mode == "rgb" else {
        "base_camera": lambda raw: np.zeros((image_size, image_size, 3), np.uint8)}
    return ForeignEnvAdapter(
        env, emb, views, state=["agent/qpos", "agent/qvel", "ee_pose_base", goal_in_base, "extra/is_grasped"],
        success="success", instruction="pick up the cube and move it to the goal",
        make_expert=lambda adapter, noise, seed: PickCubeExpert(adapter, noise, seed),
        image_shape=(image_size, image_size), make_labeller=_labeller,
        privileged_state=lambda adapter: cube_state(adapter.unwrapped), privileged_names=CUBE_STATE_NAMES,
        render_views=_render_views)


def _render_views(adapter) -> dict:
    """The base camera at the current state, rendered now by ManiSkill's own sensor observation (what
    ``obs_mode="rgb"`` runs at every step, hiding the goal marker; it renders in either obs mode)."""
    return {"base_camera": adapter.unwrapped._get_obs_sensor_data()["base_camera"]["rgb"]}


def _labeller(adapter):
    return PickCubeLabeller(adapter)


def _topdown(yaw: float) -> np.ndarray:
    """TCP rotation (world) for a top-down grasp closing along ``yaw``: TCP z down, y the closing direction."""
    close = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    approach = np.array([0.0, 0.0, -1.0])
    return np.column_stack([np.cross(close, approach), close, approach])


class PickCubeExpert(ScriptedExpert):
    """Privileged PickCube expert: above the cube, down, close, carry to the goal, hold still.

    Every step it moves the TCP target at most ``step_m`` toward the phase's goal (a top-down grasp aligned with the
    cube's yaw) and converts it to the layout's action: Pinocchio IK on ManiSkill's URDF for joint deltas, the
    clipped pose error for EE deltas. Noise: Gaussian action noise, one grasp-point offset per episode
    (``waypoint_std``) and random smooth perturbation segments.
    """

    step_m = 0.02  # m of TCP motion per step (the controllers allow 0.1 m / 0.1 rad)

    def __init__(self, adapter, noise: ExpertNoise | None = None, seed: int | None = None):
        from dt_gym.kinematics import RobotKinematics

        self.adapter, self.sim = adapter, adapter.unwrapped
        self.emb = adapter.embodiment
        self.noise = noise or ExpertNoise()
        self.rng = np.random.default_rng(seed)
        self.kin = RobotKinematics(self.emb.urdf_path(), _JOINTS, self.emb.ee_frame)
        self.root = _np(self.sim.agent.robot.pose.raw_pose).astype(np.float64)
        self.offset = self.rng.normal(0.0, self.noise.waypoint_std, 3) if self.noise.waypoint_std > 0 else np.zeros(3)
        self.done, self.phase, self._steps, self._perturb, self._rot_error = False, "above", 0, [], np.inf

    def _goal(self) -> tuple[np.ndarray, float]:
        """World TCP goal position of the current phase and the gripper command."""
        cube = _np(self.sim.cube.pose.raw_pose).astype(np.float64)
        grasp = cube[:3] + self.offset
        if self.phase in ("above", "reopen"):  # reopen: the labeller's open-and-rise after a missed grasp
            return grasp + [0.0, 0.0, 0.08], 1.0
        if self.phase == "down":
            return grasp, 1.0
        if self.phase == "close":
            return grasp, -1.0
        return _np(self.sim.goal_site.pose.p).astype(np.float64), -1.0  # carry / hold

    def _advance(self, tcp_world: np.ndarray, goal: np.ndarray) -> None:
        """Next phase once the goal is reached (or the phase's step budget is spent); done after the hold."""
        self._steps += 1
        reached = (np.linalg.norm(tcp_world[:3] - goal) < (0.006 if self.phase == "down" else 0.01)
                   and self._rot_error < 0.05)
        timed = self._steps >= _LIMITS[self.phase]
        if self.phase == "hold":
            self.done = timed
        elif timed or (reached and self.phase != "close"):
            self.phase, self._steps = _PHASES[_PHASES.index(self.phase) + 1], 0

    def _target(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]:
        """``(q, tcp_world, phase goal, grip, next TCP target (7,))`` of the current phase: one ``step_m`` toward
        the goal, a top-down rotation aligned with the cube's yaw (sets the rotation error ``_advance`` reads)."""
        q = _np(self.sim.agent.robot.get_qpos()).astype(np.float64)
        tcp_world = _np(self.sim.agent.tcp.pose.raw_pose).astype(np.float64)
        goal, grip = self._goal()
        yaw_of_cube = cube_yaw(_np(self.sim.cube.pose.raw_pose)[3:].astype(np.float64))
        close = quat_to_matrix(tcp_world[3:])[:, 1]  # the fingers close along the TCP's y axis
        tcp_yaw = float(np.arctan2(close[1], close[0]))
        # a cube and a parallel gripper are symmetric under quarter turns: take the grasp nearest to the TCP now
        yaw = tcp_yaw + (yaw_of_cube - tcp_yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4
        target_rot = matrix_to_quat(_topdown(yaw))
        self._rot_error = quat_angle(tcp_world[3:], target_rot)
        step = goal - tcp_world[:3]
        step *= min(1.0, self.step_m / max(np.linalg.norm(step), 1e-9))
        return q, tcp_world, goal, grip, np.concatenate([tcp_world[:3] + step, target_rot])

    def command_now(self) -> np.ndarray:
        """The clean ``(A,)`` action of the current phase at the current state (no noise, no phase change)."""
        q, tcp_world, _, grip, target = self._target()
        a = self._command(q, tcp_world, target, grip)
        a[list(self.emb.gripper_action)] = grip
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def act(self, obs: dict, info: dict) -> np.ndarray:
        q, tcp_world, goal, grip, target = self._target()
        if self._perturb:
            a = self._perturb.pop(0)
        else:
            a = self._command(q, tcp_world, target, grip)
            if self.noise.perturb_prob > 0 and self.rng.random() < self.noise.perturb_prob:
                d = self.rng.normal(0.0, self.noise.perturb_scale, self.emb.action_dim)
                self._perturb = [d * (1 - abs(2 * k / self.noise.perturb_steps - 1)) for k in
                                 range(self.noise.perturb_steps)]
        self._advance(tcp_world, goal)
        if self.noise.action_std > 0:
            a = a + self.noise.action_std * self.rng.standard_normal(a.shape)
        a[list(self.emb.gripper_action)] = grip  # noise moves the arm, not the grip
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def _command(self, q: np.ndarray, tcp_world: np.ndarray, target_world: np.ndarray, grip: float) -> np.ndarray:
        emb = self.emb
        a = np.zeros(emb.action_dim)
        base_inv = pose_inverse(self.root)
        target = pose_compose(base_inv, target_world)
        if emb.ee_delta_action:
            tcp = pose_compose(base_inv, tcp_world)
            dp = target[:3] - tcp[:3]
            err = quat_mul(target[3:], np.array([tcp[3], -tcp[4], -tcp[5], -tcp[6]]))  # base-frame rotation error
            angle = quat_angle(tcp[3:], target[3:])
            axis = err[1:] / max(np.linalg.norm(err[1:]), 1e-9) * (1.0 if err[0] >= 0 else -1.0)
            phys = np.concatenate([dp, axis * min(angle, 0.1)])
            scale = np.asarray(emb.action_scale)[list(emb.ee_delta_action)]
            a[list(emb.ee_delta_action)] = np.clip(phys / scale, -1.0, 1.0)
        else:
            sol = self.kin.ik(q, target, active=PANDA_ARM_JOINTS, iters=40)[0]
            a[:7] = np.clip((sol[:7] - q[:7]) / 0.1, -1.0, 1.0)
        return a


# ---------------------------------------------------------------- state-only labels and the privileged state
ALIGN = 0.01  # m, TCP-to-cube horizontal distance below which the expert descends (its "above" tolerance)
AT_GRASP = 0.008  # m, TCP-to-grasp-point distance at which it closes (its "down" tolerance 6 mm, plus slack)
EMPTY_GAP = 0.03  # m, finger gap below which a closed gripper holds nothing (the cube is 4 cm wide)
OPEN_GAP = 0.07  # m, finger gap above which the gripper counts as open (fully open: 8 cm)
REACH = 0.85  # m, TCP distance from the Panda's base beyond which no grasp is scripted


def cube_yaw(quat_wxyz: np.ndarray) -> float:
    """Yaw (rad, about world z) of a quaternion (w, x, y, z)."""
    w, x, y, z = quat_wxyz
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y ** 2 + z ** 2)))


def cube_state(sim) -> np.ndarray:
    """``(5,)`` float32 ``CUBE_STATE_NAMES`` of the ``PickCube-v1`` env ``sim`` (unwrapped): position in the
    robot's base frame (m), ``cos / sin`` of four times the yaw."""
    root = _np(sim.agent.robot.pose.raw_pose).astype(np.float64)
    cube = _np(sim.cube.pose.raw_pose).astype(np.float64)
    p = pose_compose(pose_inverse(root), cube)
    yaw = 4.0 * cube_yaw(p[3:])
    return np.array([*p[:3], np.cos(yaw), np.sin(yaw)], np.float32)


class PickCubeLabeller(PickCubeExpert):
    """The clean :class:`PickCubeExpert`'s action at the current state, from that state alone (module docstring).

    Args:
        adapter: the PickCube :class:`~dt_gym.envs.foreign.ForeignEnvAdapter` (``make_pick_cube``).

    Attributes:
        phase: the phase the latest :meth:`label` inferred (``"above"``, ``"down"``, ``"close"``, ``"carry"``,
            ``"reopen"``).
    """

    def __init__(self, adapter):
        super().__init__(adapter, None, 0)
        self.phase = ""

    def infer_phase(self) -> str:
        """The expert's phase at this state (raises :class:`LabelUnavailable`)."""
        sim = self.sim
        cube = _np(sim.cube.pose.p).astype(np.float64)
        tcp = _np(sim.agent.tcp.pose.p).astype(np.float64)
        if cube[2] < -0.01:
            raise LabelUnavailable("cube_off_table", f"cube at z = {cube[2]:.3f} m")
        base = _np(sim.agent.robot.pose.p).astype(np.float64)
        if np.linalg.norm(cube[:2] - base[:2]) > REACH:
            raise LabelUnavailable("cube_out_of_reach", f"cube {np.linalg.norm(cube[:2] - base[:2]):.2f} m away")
        if bool(_np(sim.agent.is_grasping(sim.cube))):
            return "carry"
        q = _np(sim.agent.robot.get_qpos()).astype(np.float64)
        gap = float(q[7] + q[8])
        if gap < EMPTY_GAP:
            return "reopen"
        if np.linalg.norm(tcp - cube) < AT_GRASP:
            return "close"
        if gap < OPEN_GAP:
            return "reopen"  # half-closed away from the grasp point: open before anything else
        return "down" if np.linalg.norm(tcp[:2] - cube[:2]) < ALIGN else "above"

    def label(self, obs: dict | None = None, info: dict | None = None) -> np.ndarray:
        """Normalized ``(A,)`` float32 action for the current state (``obs`` / ``info`` are not needed: the
        simulator is read directly). Raises :class:`LabelUnavailable`."""
        self.phase = self.infer_phase()
        return self.command_now()
