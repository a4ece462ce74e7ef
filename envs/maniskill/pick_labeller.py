"""State-only expert labels for the Fetch scene's picks (``pick_bowl``, ``pick_apple``): the scripted expert's action
at *any* state (DAgger / DART labels, ``env.unwrapped.make_labeller()``).

The scripts (:func:`~dt_gym.envs.maniskill.expert_scripts.pick_bowl`, ``pick_apple``) drive to a stand-off, pre-shape,
come above the grasp point (the bowl's near rim, top-down; the apple, top-down, approached along the line the robot
stands on), descend, close for 6 steps, lift (15 cm / 10 cm), fold the arm to rest holding the object (the apple's
fold backs the base out of the fridge for 10 steps) and wait. :class:`PickLabeller` infers the phase from the
state (see :mod:`~dt_gym.envs.maniskill.script_labeller`):

* ``lift``: the object is grasped and less than the lift above where it rests (the remaining lift, measured by the
  object's height above its resting height, since the gripper carries it);
* ``rest`` / ``done``: grasped and lifted: fold the arm (backing out of the fridge until the base is ``BACK_OFF``
  behind its stand-off), then hold the rest pose;
* ``close``: at the grasp point with the fingers open or closing; ``reopen``: closed on nothing at the object;
* ``descend`` / ``above`` / ``approach``: as every script's reach.

An object that has fallen off what it rests on (the floor, below the drawer or the shelf) has no scripted
continuation: :class:`~dt_gym.envs.errors.LabelUnavailable` ``"object_dropped"``.

Example:
    >>> # labeller = env.unwrapped.make_labeller(); a = labeller.label()   # (13,) float32 in [-1, 1]
"""

from __future__ import annotations

import numpy as np

from dt_gym.envs.errors import LabelUnavailable
from dt_gym.envs.maniskill.expert_scripts import APPLE_REACH, CLOSED, OPEN, Q_TOPDOWN, REACH, pose
from dt_gym.envs.maniskill.motion import rotation
from dt_gym.envs.maniskill.script_labeller import FINGERS_STILL, ScriptLabeller, np_first
from dt_gym.envs.maniskill.spawn import base_clearance

__all__ = ["PickLabeller", "make_pick_labeller", "PICK_SUBTASKS"]

PICK_SUBTASKS = ("pick_bowl", "pick_apple")
EMPTY_GAP = 0.005  # m, finger gap below which a closed gripper holds nothing
OPEN_GAP = 0.09  # m, finger gap above which the gripper counts as open (fully open: 0.1)
AT_GRASP = 0.02  # m, gripper to grasp point within which closed fingers hold the object (or closed on nothing)
DROPPED = 0.05  # m below its resting height at which an object has fallen off its support
LIFTED = 0.02  # m above its resting height at which an object between closed fingers is carried
BACK_OFF = 0.1  # m behind its stand-off at which the apple's fold stops backing the base (10 steps at 0.3 m/s)


class PickLabeller(ScriptLabeller):
    """The clean pick expert's action at the env's current state, from that state alone (module docstring).

    Args:
        adapter: the :class:`~dt_gym.envs.maniskill.adapter.FetchGymAdapter` of a ``FetchSetTable-PickBowl`` /
            ``-PickApple`` env, or a wrapper around it.
    """

    def __init__(self, adapter):
        super().__init__(adapter, PICK_SUBTASKS)
        self.bowl = self.subtask == "pick_bowl"
        L = self.sim.layout
        self.obj = self.sim.scene_builder.bowl if self.bowl else self.sim.scene_builder.apple
        # where the object rests (the bowl's origin is its bottom centre, the apple's its centre; see spawn.py)
        self.rest_z = L.drawer_z + L.wall + 1e-3 if self.bowl else L.shelf_z + L.wall + L.apple_radius + 1e-3
        self.lift = 0.15 if self.bowl else 0.1

    def _object(self) -> np.ndarray:
        return np_first(self.obj.pose.raw_pose)

    def _grasp(self, obj: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(grasp pose (7,), pre-grasp pose (7,), stand-off (x, y, yaw))`` the script computes for the object now."""
        L = self.sim.layout
        if self.bowl:
            p = np.array([obj[0] - L.bowl_radius + 0.004, obj[1], obj[2] + L.bowl_height - 0.004])
            return pose(p, Q_TOPDOWN), pose(p + [0, 0, 0.12], Q_TOPDOWN), np.array([p[0] - REACH, p[1], 0.0])
        apple = obj[:3]
        door = float(self.sim.scene_builder.fridge.qpos[0, 0])
        # the script's heading: along the line from where the robot stood at the episode's start (the scene's
        # spawn, not the script's memory), turned away from an open door if it is in the way; from where the robot
        # is now it would turn with every centimetre the base is off that line
        start = np.asarray(self.sim.episode_init.robot_xy, dtype=np.float64)
        direct = float(np.clip(np.arctan2(*(apple[:2] - start)[::-1]), -0.5, 0.3))
        for yaw in direct + np.array([0.0, -0.15, -0.3, -0.45, 0.15]):
            xy = apple[:2] - APPLE_REACH * np.array([np.cos(yaw), np.sin(yaw)])
            if base_clearance(L, xy, 0.0, door) > 0.36:
                break
        q = rotation([0, 0, -1], [np.cos(yaw), np.sin(yaw), 0])
        p = apple + [0, 0, 0.005]
        return pose(p, q), pose(p + [0, 0, 0.12], q), np.array([xy[0], xy[1], yaw])

    def command(self):
        obj = self._object()
        height = obj[2] - self.rest_z
        grasp, above, base_goal = self._grasp(obj)
        ee = self.motion.ee_pose()
        gap, speed = self.gap()
        near = np.linalg.norm(ee[:3] - grasp[:3]) < AT_GRASP
        if near and speed < -FINGERS_STILL and height < 0.01:
            return self.hold("close", CLOSED)  # the fingers are closing round the object: let them
        # held: the contact test, or the fingers at rest round the grasp point (ManiSkill's is_grasping misses some
        # rim grasps of the bowl that lift it all the same)
        held = bool(np_first(self.sim.agent.is_grasping(self.obj, max_angle=30))) or (
            near and EMPTY_GAP <= gap < OPEN_GAP and abs(speed) <= FINGERS_STILL) or (
            height > LIFTED and EMPTY_GAP <= gap < OPEN_GAP)  # off its support, so carried (a held bowl tilts)
        if held:
            if height < self.lift - 0.02:  # lift first: folding from the grasp would drag the object
                goal = pose(ee[:3] + [0, 0, self.lift - height], ee[3:])
                cmd = self.first("lift", self.expert.move_ee(goal, CLOSED, tol=0.02 if self.bowl else 0.015,
                                                             ang_tol=0.2, max_steps=25))
                if cmd is not None:
                    return cmd
            return self.rest(CLOSED, base=None if self.bowl else self._backing)
        if height < -DROPPED:
            raise LabelUnavailable("object_dropped", f"{self.subtask}: the object is {-height:.2f} m below its support")
        if near and gap < OPEN_GAP and (gap < EMPTY_GAP or speed > FINGERS_STILL):
            return self.hold("reopen", OPEN)  # closed on nothing (or opening again): open before the next try
        cmd = self.reach(lambda: self._grasp(self._object())[0], lambda: above, base_goal, OPEN, tol=0.006)
        return cmd if cmd is not None else self.hold("close", CLOSED)

    def _backing(self) -> tuple[float, float]:
        """The apple's fold backs the base out of the fridge for its first 10 steps: here, until the base is
        ``BACK_OFF`` behind the stand-off it grasped from (the apple's resting place gives that stand-off)."""
        _, _, goal = self._grasp(np.asarray(self.sim.episode_init.apple_pos, dtype=np.float64))
        x, y, _ = self.motion.base_se2()
        behind = float(np.dot(goal[:2] - [x, y], [np.cos(goal[2]), np.sin(goal[2])]))
        return (-0.3 if behind < BACK_OFF else 0.0), 0.0


def make_pick_labeller(adapter) -> PickLabeller:
    """The ``make_labeller`` factory of the Fetch pick subtasks."""
    return PickLabeller(adapter)
