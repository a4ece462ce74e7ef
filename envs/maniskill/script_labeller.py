"""What every Fetch scene labeller shares: the state readers, the fresh-primitive trick, and the reach.

The Fetch expert's subtask scripts (:mod:`dt_gym.envs.maniskill.expert_scripts`) are generators: where they are in
their script is their memory. A labeller infers that place from the simulator state and takes the first command of
a *fresh* copy of the clean expert's primitive for it (:meth:`ScriptLabeller.first`). The primitives read the live
state every step, so where the script is inside one the label is what it commands, and a primitive that has
already reached its goal ends at once, so the next phase answers.

:meth:`ScriptLabeller.reach` is the first four moves every script makes: drive to a stand-off (through the
planner's staging points still ahead), pre-shape the arm for the pre-grasp pose (planned from the reset pose, as the
script plans it once at its start), move straight above the grasp point, descend. Subclasses say where those
points are and what comes after (:mod:`~dt_gym.envs.maniskill.drawer_labeller`,
:mod:`~dt_gym.envs.maniskill.pick_labeller`, :mod:`~dt_gym.envs.maniskill.fridge_labeller`).
"""

from __future__ import annotations

import abc
from collections.abc import Callable

import numpy as np

from dt_gym.envs.maniskill.expert_scripts import base_path
from dt_gym.envs.maniskill.experts import FetchSetTableExpert
from dt_gym.envs.maniskill.motion import ARM_REST, TORSO_ARM_REST, Command
from dt_gym.envs.maniskill.spawn import nearest_on_segment
from dt_gym.geometry import pose_compose, wrap_angle

__all__ = ["ScriptLabeller", "FINGERS", "AT_REST", "PRESHAPED", "FINGERS_STILL"]

FINGERS = (13, 14)  # sim qpos indices of the two finger joints (each 0 closed .. 0.05 m open)
FINGERS_STILL = 0.01  # m/s, mean finger joint speed below which the fingers have stopped
PRESHAPED = 0.02  # rad, the scripts' joint tolerance for the pre-grasp arm pose
AT_REST = 0.03  # rad, move_joints' default tolerance (the rest pose)
VIA_NEAR = 0.45  # m from the stand-off within which staging points behind the robot are passed (they lie 0.3..0.9 m
#   before it); farther out, a fresh plan may route the robot back round an obstacle, as the script's plan did
OFF_PATH = 0.25  # m off the path planned from the spawn beyond which the labeller plans from where the robot is
SWUNG = 0.3  # rad: an arm this near its pre-shape is at the pre-shape's end or past it; this near rest, folded


def np_first(t) -> np.ndarray:
    """The first env's row of a batched ManiSkill tensor, as float64."""
    return t[0].cpu().numpy().astype(np.float64)


class ScriptLabeller(abc.ABC):
    """Base of the Fetch scene's state-only labellers (module docstring).

    Args:
        adapter: the :class:`~dt_gym.envs.maniskill.adapter.FetchGymAdapter`, or a wrapper around it (any reset
            state; the live scene is read on every call).
        subtasks: the subtask names this labeller handles (``TypeError`` for another).

    Attributes:
        phase: the phase the latest :meth:`label` inferred.
    """

    def __init__(self, adapter, subtasks: tuple[str, ...]):
        adapter = adapter.unwrapped  # a gym.make env: its FetchGymAdapter
        self.adapter = adapter
        self.sim = adapter.sim_env
        self.subtask = self.sim.subtask.name
        if self.subtask not in subtasks:
            raise TypeError(f"{type(self).__name__} labels {subtasks}, not the {self.subtask!r} subtask")
        self.expert = FetchSetTableExpert(adapter)  # clean: only its primitives are used
        self.motion = self.expert.motion
        self.phase = ""

    # ------------------------------------------------------------------ labelling
    def label(self, obs: dict | None = None, info: dict | None = None) -> np.ndarray:
        """Normalized ``(13,)`` float32 action for the current state (``obs`` / ``info`` are not needed: the
        simulator is read directly); sets :attr:`phase`. Reads the state only: the scene is unchanged. Raises
        :class:`~dt_gym.envs.errors.LabelUnavailable` on a state no scripted continuation exists for."""
        return np.clip(self.motion.action(self.command()), -1.0, 1.0).astype(np.float32)

    @abc.abstractmethod
    def command(self) -> Command:
        """The script's command at the current state."""

    # ------------------------------------------------------------------ state readers
    def joint(self) -> float:
        """The subtask articulation's joint value (drawer opening m, or door angle rad)."""
        return float(self.sim.articulation.qpos[0, 0])

    def joint_speed(self) -> float:
        """Its joint speed (m/s or rad/s)."""
        return float(self.sim.articulation.qvel[0, 0])

    def gap(self) -> tuple[float, float]:
        """``(finger gap m, mean finger joint speed m/s: < 0 closing, > 0 opening)``."""
        q = self.motion.qpos()
        v = np_first(self.sim.agent.robot.get_qvel())
        return float(q[FINGERS[0]] + q[FINGERS[1]]), float(v[list(FINGERS)].mean())

    # ------------------------------------------------------------------ commands
    def first(self, phase: str, gen) -> Command | None:
        """The first command of a fresh primitive (``None`` when it has already reached its goal)."""
        cmd = next(gen, None)
        if cmd is not None:
            self.phase = phase
        return cmd

    def hold(self, phase: str, grip: float, v: float = 0.0) -> Command:
        """Hold the arm where it is (the grip and the base as given)."""
        self.phase = phase
        return Command(arm=self.motion.arm_joints(), grip=grip, v=v)

    def rest(self, grip: float, base=None) -> Command:
        """Fold the arm to rest (``base``: the whole-body ``(v, w)`` while it folds), then hold it there (the
        scripts' ``settle``: done once the env reports success)."""
        if np.max(np.abs(ARM_REST - self.motion.arm_joints())) >= AT_REST:
            cmd = self.first("rest", self.expert.move_joints(ARM_REST, grip, max_steps=60, base=base))
            if cmd is not None:
                return cmd
        self.phase = "done"
        return Command(arm=ARM_REST, grip=grip)

    def reach(self, target: Callable[[], np.ndarray], above: Callable[[], np.ndarray], base_goal: np.ndarray,
              grip: float, tol: float, clear: Callable[[np.ndarray], np.ndarray | None] | None = None,
              preshape: np.ndarray | None = None) -> Command | None:
        """Approach, pre-shape, come above the grasp point and descend to it; ``None`` once the gripper is there.

        Args:
            target: the grasp (or push) pose, world ``(7,)``, read now (it may move).
            above: the pre-grasp pose the script comes down from (``(7,)``).
            base_goal: the stand-off ``(x, y, yaw)`` the script drives to.
            grip: the grip the script approaches with.
            tol: the descent's position tolerance (m).
            clear: ``ee_pose -> goal`` of a straight move out of the furniture first, or ``None`` where none is needed.
            preshape: the pose the script plans its pre-shape for, where that is not ``above()`` (``(7,)``).
        """
        ex, ee = self.expert, self.motion.ee_pose()
        t, a = target(), above()
        d = ee[:3] - t[:3]
        if np.hypot(d[0], d[1]) < 0.015 and -0.02 < d[2] < a[2] - t[2] + 0.015:  # over the grasp point: down
            return self.first("descend", ex.move_ee(target, grip, tol=tol, lin_speed=0.25))
        # the script plans the pre-shape once, from the reset pose it starts in; so does the label, at every state
        # (the arm is redundant: planned from where it is half way, the IK would land elsewhere on the solutions)
        arm = self.motion.plan(a if preshape is None else preshape, base_goal, from_q=TORSO_ARM_REST)
        off = np.inf if arm is None else np.max(np.abs(arm - self.motion.arm_joints()))
        goal = clear(ee) if clear is not None and off >= SWUNG else None  # not the pre-shape's own end
        if goal is not None:
            cmd = self.first("clear", ex.move_ee(goal, grip, tol=0.02, ang_tol=np.pi, max_steps=40))
            if cmd is not None:
                return cmd
        x, y, th = self.motion.base_se2()
        rho = np.hypot(base_goal[0] - x, base_goal[1] - y)
        along = float(np.dot(base_goal[:2] - [x, y], [np.cos(th), np.sin(th)]))
        # parked: the drive has ended (drive_to's own test), or it ended and the base drifted a little while the
        # arm swung (the arm is then near its pre-shape; the script does not drive again)
        drifted = abs(along) < 0.06 and abs(wrap_angle(base_goal[2] - th)) < 0.1 and off < SWUNG
        if rho < 0.15 and (drifted or next(ex.drive_to(base_goal[:2], base_goal[2], grip=grip, arm=arm), None)
                           is None):
            # parked. The pre-shape puts the gripper near `above` (the base's lateral error is left to the arm):
            # once the arm is there, or past it on the straight move to `above` that follows, that move goes on
            near = arm is None or off < PRESHAPED
            if not near:  # late in the pre-shape or past it, and the gripper no farther from `above` than it puts it
                q8 = np.concatenate([self.motion.arm_q()[:1], arm])
                pre = pose_compose(self.motion.base_pose(), self.motion.kin.fk(q8))[:3]
                near = off < SWUNG and np.linalg.norm(ee[:3] - a[:3]) <= np.linalg.norm(pre - a[:3]) + 0.005
            if not near:
                return self.first("approach", ex.move_joints(arm, grip, tol=PRESHAPED))
            cmd = self.first("above", ex.move_ee(above, grip, tol=0.015, ang_tol=0.08))
            return cmd if cmd is not None else self.first("descend", ex.move_ee(target, grip, tol=tol,
                                                                                   lin_speed=0.25))
        ready = abs(wrap_angle(base_goal[2] - th)) < 0.6  # drive_to's arm_yaw: the script pre-shapes from here on
        q = self.motion.arm_joints()
        if not ready and np.max(np.abs(ARM_REST - q)) > SWUNG and (arm is None or np.max(np.abs(
                q - nearest_on_segment(q, ARM_REST, arm))) > SWUNG):
            # the script drives and turns with the arm folded, or part way along its pre-shape when a turn takes
            # the heading out of range; an arm left elsewhere by a perturbation would sweep the furniture: fold it
            cmd = self.first("fold", ex.move_joints(ARM_REST, grip, tol=SWUNG))
            if cmd is not None:
                return cmd
        for via in self._vias(base_goal, np.array([x, y]), rho):
            cmd = self.first("approach", ex.drive_to(via, None, grip=grip, pos_tol=0.15))
            if cmd is not None:
                return cmd
        return self.first("approach", ex.drive_to(base_goal[:2], base_goal[2], grip=grip, arm=arm))

    def _vias(self, base_goal: np.ndarray, xy: np.ndarray, rho: float) -> list[np.ndarray]:
        """The staging points still ahead of the robot on its way to ``base_goal``.

        The script plans its path once, from where the episode put the robot; planned afresh from every state the
        choice can flip between two staging points and the base oscillates. So the path is planned from the
        episode's spawn, and the robot heads for the end of the leg it is nearest to. A robot pushed more than
        ``OFF_PATH`` off that path gets a path planned from where it is (as a script restarted there would)."""
        init = self.sim.episode_init
        spawn = np.array([*init.robot_xy, init.robot_yaw], dtype=np.float64)
        vias = base_path(self.expert, base_goal, start=spawn)
        points = [spawn[:2], *vias, base_goal[:2]]
        legs = [np.linalg.norm(xy - nearest_on_segment(xy, a, b)) for a, b in zip(points[:-1], points[1:])]
        if min(legs) < OFF_PATH:
            return vias[int(np.argmin(legs)):]
        fresh = base_path(self.expert, base_goal)
        # near the goal, a staging point no nearer it than the robot is a stage behind it
        return [v for v in fresh if not (rho < VIA_NEAR and np.linalg.norm(v - base_goal[:2]) >= rho)]
