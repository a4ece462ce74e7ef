"""State-only expert labels for the Fetch scene's fridge door (``open_fridge``, ``close_fridge``): the scripted
expert's action at *any* state (DAgger / DART labels, ``env.unwrapped.make_labeller()``).

The scripts (:func:`~dt_gym.envs.maniskill.expert_scripts.open_fridge`, ``close_fridge``) work in the door's frame
(:func:`~dt_gym.envs.maniskill.expert_scripts.door_point`: ``x_d`` along the door's inner normal, ``y_d`` from the
hinge along the door, ``z`` up), which turns with the door. :class:`FridgeLabeller` reads the gripper in that frame
and infers the script's place from it, the door's angle and the fingers (see
:mod:`~dt_gym.envs.maniskill.script_labeller`):

* open: ``pull`` (fingers shut round the bar, the door not yet past the script's target: the whole-body track that
  swings the handle round the hinge) / ``close`` (at the grasp point, fingers open or closing) / ``reopen`` (shut on
  nothing at the bar) / ``release`` (opened, fingers still shut) / ``lift`` (up off the bar) / ``out`` (along the
  bar towards the door's free edge, so folding cannot drag the door back) / ``descend`` / ``above`` / ``approach`` /
  ``fold`` / ``rest`` / ``done``;
* close: ``push`` (the closed finger pad on the door's outer face, the door not yet shut: the whole-body track that
  pushes it round) / ``retract`` (shut, the gripper still at the door) / ``descend`` / ``above`` / ``approach`` /
  ``fold`` / ``rest`` / ``done``.

What the scripts remember, the state stands in for: the stand-off is planned from the door angle and robot position
the episode started with (``sim.episode_init``; once the door has moved more than ``MOVED`` off it, from the door and
robot now), the 5-step close and 3-step release become conditions on the fingers, and the fold's 10 backing steps
become "back while the arm is farther from rest than ``FOLDED_BACK`` and the base is near the fridge". Every door
angle has a scripted continuation (a door let go half way is grasped again where it now is), so this labeller
refuses none.

Example:
    >>> # labeller = env.unwrapped.make_labeller(); a = labeller.label()   # (13,) float32 in [-1, 1]
"""

from __future__ import annotations

import numpy as np

from dt_gym.envs.maniskill.expert_scripts import (
    CLOSED,
    DOOR_OPEN_TARGET,
    HALF,
    REACH,
    door_facing_base,
    door_frame,
    door_point,
    pose,
    q_door,
)
from dt_gym.envs.maniskill.motion import ARM_REST
from dt_gym.envs.maniskill.script_labeller import FINGERS_STILL, ScriptLabeller
from dt_gym.envs.maniskill.spawn import fridge_clearance

__all__ = ["FridgeLabeller", "make_fridge_labeller", "FRIDGE_SUBTASKS"]

FRIDGE_SUBTASKS = ("open_fridge", "close_fridge")
EMPTY_GAP = 0.008  # m, finger gap below which a closed gripper holds nothing (the bar is 2 cm)
OPEN_GAP = 0.045  # m, finger gap above which the gripper is open round the bar (HALF: 0.06)
SHUT = 0.004  # fraction of the door's range below which close_fridge stops pushing
SPRING_BACK = 0.06  # rad the door may swing back after the pull lets go (still opened, as the script has it; measured
#   up to 0.04, and 0.06 stays above the success threshold)
OUT_ALONG = 0.12  # m along the bar past its grasp point up to which the gripper moves out before folding
OUT_HEIGHT = 0.06  # m above the grasp point above which the gripper moves out along the bar (lower and off the
#   bar's middle, the arm folds, as after the script's move out stalls)
DOOR_STILL = 0.05  # rad/s, door speed below which the door is at rest
FOLDED_BACK = {"open_fridge": 0.4, "close_fridge": 1.55}  # rad, arm to rest (max over joints) below which the fold
#   stops backing the base (where the script's 10 backing steps end over 8 clean episodes, seeds 300000+: open
#   0.31..0.46, close 1.45..1.81)
MOVED = 0.1  # rad off its starting angle beyond which the door has been moved (the approach is planned afresh)
NEAR_FRIDGE = 0.9  # m, base centre to the fridge and its door within which a folding arm backs the base
PUSH_HEIGHT = -0.015  # m above the push point below which the pad is down at the door: a descent to a door that
#   swings away overshoots the point by 1..2 cm before the script's track takes over


class FridgeLabeller(ScriptLabeller):
    """The clean fridge expert's action at the env's current state, from that state alone (module docstring).

    Args:
        adapter: the :class:`~dt_gym.envs.maniskill.adapter.FetchGymAdapter` of a ``FetchSetTable-OpenFridge`` /
            ``-CloseFridge`` env, or a wrapper around it.
    """

    def __init__(self, adapter):
        super().__init__(adapter, FRIDGE_SUBTASKS)
        self.opening = self.subtask == "open_fridge"
        L = self.sim.layout
        if self.opening:  # the grasp point: fingers round the handle bar (expert_scripts.open_fridge)
            self.grasp = np.array([-(0.5 * L.wall + L.handle_standoff), L.door_radius, L.door_handle_z - 0.004])
            self.up = 0.104  # the pre-grasp point and the lift off the bar: 10 cm above the bar
        else:  # the push point: the closed finger pad against the door's outer face (close_fridge)
            self.grasp = np.array([-(0.5 * L.wall + 0.04), L.door_radius + 0.05, L.door_handle_z + 0.1])
            self.up = 0.08

    # ------------------------------------------------------------------ door frame
    def _world(self, p_d: np.ndarray, angle: float | None = None) -> np.ndarray:
        return door_point(self.expert, float(p_d[0]), float(p_d[1]), float(p_d[2]), angle)

    def _start(self) -> tuple[float, np.ndarray]:
        """``(door angle, robot xy)`` the script plans its approach from: the episode's start, as the simulator
        stores it (float32: the drive planner's choice of staging point can flip with the last digits), or, once the
        door has moved off it by more than ``MOVED`` (a pull or push lost half way), the door and robot now (the
        script started over from here would plan so)."""
        init = self.sim.episode_init
        th0 = float(np.float32(init.door))
        if abs(self.joint() - th0) <= MOVED:
            return th0, np.asarray(init.robot_xy, dtype=np.float64)
        return self.joint(), self.motion.base_se2()[:2]

    def _base_goal(self, th: float, xy: np.ndarray) -> np.ndarray:
        """The stand-off the script drives to, planned from door angle ``th`` and robot position ``xy``."""
        return door_facing_base(self.expert, self._world(self.grasp, th), th, REACH,
                                spread=0.0 if self.opening else 0.5, start=xy)

    # ------------------------------------------------------------------ phases
    def command(self):
        a = self.joint()
        ee = self.motion.ee_pose()
        d = door_frame(self.expert, ee[:3], a) - self.grasp
        return self._open(a, ee, d) if self.opening else self._close(a, ee, d)

    def _reach(self, grip: float, tol: float):
        def at(dz: float):
            return lambda: pose(self._world(self.grasp + [0.0, 0.0, dz]), q_door(self.joint()))

        # the script plans the pre-shape for the pre-grasp point at the door's angle it starts from, 10 / 8 cm up
        th0, xy0 = self._start()
        up = 0.1 if self.opening else 0.08
        preshape = pose(self._world(self.grasp + [0.0, 0.0, up], th0), q_door(th0))
        return self.reach(at(0.0), at(self.up), self._base_goal(th0, xy0), grip, tol=tol, preshape=preshape)

    def _open(self, a: float, ee: np.ndarray, d: np.ndarray):
        L, ex = self.sim.layout, self.expert
        gap, speed = self.gap()
        # the bar runs along the door: the fingers may slide along it a few cm while they pull
        at_bar = abs(d[0]) < 0.03 and abs(d[1]) < 0.05 and abs(d[2]) < 0.016
        pull_to = DOOR_OPEN_TARGET * L.door_max_angle
        if a <= pull_to and at_bar and gap < OPEN_GAP:
            if gap < EMPTY_GAP or (speed > FINGERS_STILL and abs(self.joint_speed()) < DOOR_STILL):
                # shut on nothing: open again before the next try, and go on opening (the pull also forces the
                # fingers apart, but with the door moving)
                return self.hold("reopen", HALF)
            if speed < -FINGERS_STILL and gap > 1.25 * L.handle_bar and abs(self.joint_speed()) < DOOR_STILL:
                return self.hold("close", CLOSED)  # the fingers are still closing round the bar: let them
            bar = self.grasp

            def pulled():  # the script's target: the handle 0.25 rad ahead of the door
                b = min(self.joint() + 0.25, pull_to + 0.05)
                return pose(self._world(bar, b), q_door(b))

            cmd = self.first("pull", ex.track(pulled, CLOSED, done=lambda: self.joint() > pull_to, max_steps=100,
                                              lin_speed=0.5))
            if cmd is not None:
                return cmd
        if a <= pull_to - SPRING_BACK:
            return self._reach(HALF, 0.006) or self.hold("close", CLOSED)
        if at_bar and gap < OPEN_GAP:
            return self.hold("release", HALF)  # until the fingers have opened round the bar
        # let go: up off the bar, then out past the free edge (the door stays where it was let go)
        z_up = L.door_handle_z + 0.1
        out_y = L.fridge_width + 0.15
        # (the script's move out ends after 12 steps, 9..20 cm along the bar, where the arm runs out of reach,
        # and folds from there: past OUT_ALONG the label folds too)
        lift = ee[2] < z_up - 0.03 and abs(d[0]) < 0.05 and abs(d[1]) < 0.05  # still down at the bar
        if lift or (abs(d[0]) < 0.12 and -0.05 < d[1] < OUT_ALONG and d[2] > OUT_HEIGHT):
            target = pose(self._world([self.grasp[0], self.grasp[1] if lift else out_y, z_up], a), q_door(a))
            phase = "lift" if lift else "out"
            cmd = self.first(phase, ex.move_ee(target, HALF, tol=0.03, ang_tol=0.3, max_steps=12, lin_speed=0.6))
            if cmd is not None:
                return cmd
        return self.rest(HALF, base=self._backing)

    def _close(self, a: float, ee: np.ndarray, d: np.ndarray):
        L, ex = self.sim.layout, self.expert
        shut = a < SHUT * L.door_max_angle
        if not shut:
            # pushing: the pad on the door's face, or down at the push height just off it (a pushed door swings on
            # by itself, faster than the pad follows: the script's track chases it)
            on_face = -0.015 < d[0] < 0.03 and abs(d[1]) < 0.04 and abs(d[2]) < 0.012  # where the descent ends
            pushing = on_face or (-0.2 < d[0] < 0.03 and abs(d[1]) < 0.2 and -0.08 < d[2] < PUSH_HEIGHT)
            if pushing:
                push = self.grasp + [0.015, 0.0, 0.0]

                def pushed():  # the script's target: the pad 0.15 rad ahead of the door, a little into it
                    b = max(self.joint() - 0.15, -0.02)
                    return pose(self._world(push, b), q_door(max(b, 0.0)))

                cmd = self.first("push", ex.track(pushed, CLOSED, done=lambda: self.joint() < SHUT * L.door_max_angle,
                                                  max_steps=90))
                if cmd is not None:
                    return cmd
            if -0.1 < d[0] < 0.02 and abs(d[1]) < 0.04 and PUSH_HEIGHT <= d[2] < self.up - 0.02:
                # coming down to the push point of a door that moved away (reach's test of being over the point,
                # in the world, would send the arm back to its pre-shape): the descent follows the door
                return self.first("descend", ex.move_ee(lambda: pose(self._world(self.grasp), q_door(self.joint())),
                                                        CLOSED, tol=0.01, lin_speed=0.25)) or self.hold("push", CLOSED)
            return self._reach(CLOSED, 0.01) or self.hold("push", CLOSED)
        # shut: back off the door and up, by (-6, 0, +5) cm from where the push ended (the script); a state does not
        # show where that was, so the move goes on until the gripper is 3 cm above the push height (where the
        # script's ended in the episodes traced while tuning)
        if -0.2 < d[0] < 0.04 and abs(d[1]) < 0.2 and -0.1 < d[2] < 0.03:
            k = min(1.0, (0.04 - d[2]) / 0.05)
            target = pose(ee[:3] + k * np.array([-0.06, 0.0, 0.05]), ee[3:])
            cmd = self.first("retract", ex.move_ee(target, CLOSED, tol=0.02, ang_tol=0.2, max_steps=10))
            if cmd is not None:
                return cmd
        return self.rest(CLOSED, base=self._backing)

    def _backing(self) -> tuple[float, float]:
        """The fold backs the base away for its first 10 steps (0.3 m/s): here, while the arm is farther from rest
        than where those 10 steps end (``FOLDED_BACK``) and the base is near the fridge."""
        x, y, _ = self.motion.base_se2()
        near = fridge_clearance(self.sim.layout, np.array([x, y]), self.joint()) < NEAR_FRIDGE
        far = np.max(np.abs(self.motion.arm_joints() - ARM_REST)) > FOLDED_BACK[self.subtask]
        return (-0.3 if near and far else 0.0), 0.0


def make_fridge_labeller(adapter) -> FridgeLabeller:
    """The ``make_labeller`` factory of the Fetch fridge subtasks."""
    return FridgeLabeller(adapter)
