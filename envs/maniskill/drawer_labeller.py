"""State-only expert labels for the Fetch scene's drawers: the scripted expert's action at *any* state (DAgger /
DART labels, ``env.unwrapped.make_labeller()``).

:func:`~dt_gym.envs.maniskill.expert_scripts.open_drawer` and ``close_drawer`` are generators: where they are in
their script is their memory. A :class:`DrawerLabeller` infers that place from the simulator state (the drawer's
joint value, the gripper's pose relative to the handle bar, the finger gap and speed, the base pose against the
stand-off the script drives to) and asks a *fresh* copy of the matching primitive of the clean expert
(:class:`~dt_gym.envs.maniskill.experts.FetchSetTableExpert`: ``drive_to``, ``move_ee``, ``move_joints``) for its
first command. Those primitives read the live state every step, so where the script would be in that primitive,
the label is what it commands; a primitive that has already reached its goal ends at once and the next phase
answers. Where the script holds a remembered arm pose (the whole-body pull / push holds the joints of the grasp
moment) the label holds the current joints, and its fixed waits (5 steps to close, 4 to let go, 2 after the push)
become conditions on the fingers.

Phases (``phase`` after :meth:`DrawerLabeller.label`), in the order the state is tested:

* open: ``pull`` (fingers round the bar, the drawer not yet out) / ``close`` (at the grasp point, fingers open or
  still closing) / ``reopen`` (closed on nothing at the bar) / ``release`` (out, fingers still shut) / ``retract``
  (out, gripper still at the bar) / ``descend`` (over the bar) / ``above`` / ``approach`` / ``clear`` (a gripper low
  over the counter backs out first) / ``fold`` (an arm left out folds before the base drives) / ``rest`` / ``done``;
* close: ``push`` (finger pad against the bar's front, the drawer not yet shut) / ``retract`` / ``descend`` /
  ``above`` / ``approach`` / ``clear`` / ``fold`` / ``rest`` / ``done``.

The approach, pre-shape, pre-grasp move and descent are :meth:`ScriptLabeller.reach
<dt_gym.envs.maniskill.script_labeller.ScriptLabeller.reach>`, shared with the picks.

A lost handle (the gripper slipped off mid-pull, the finger rode over the bar mid-push, the drawer left part way)
is a state the script handles by starting over from where the drawer now is: every drawer state has a scripted
continuation, so this labeller refuses none (the ARX labellers refuse a fruit out of reach).

Example:
    >>> # labeller = env.unwrapped.make_labeller(); a = labeller.label()   # (13,) float32 in [-1, 1]
"""

from __future__ import annotations

import numpy as np

from dt_gym.envs.maniskill.expert_scripts import CLOSED, HALF, Q_TOPDOWN, REACH, pose
from dt_gym.envs.maniskill.script_labeller import FINGERS_STILL, ScriptLabeller, np_first

__all__ = ["DrawerLabeller", "make_drawer_labeller", "DRAWER_SUBTASKS"]

DRAWER_SUBTASKS = ("open_drawer", "close_drawer")
OPENED = 0.97  # fraction of the drawer's travel at which open_drawer stops pulling
SHUT = 0.002  # m, drawer opening below which close_drawer stops pushing
EMPTY_GAP = 0.008  # m, finger gap (sum of both joints) below which a closed gripper holds nothing
OPEN_GAP = 0.045  # m, finger gap above which the gripper is open round the 2 cm bar (HALF: 0.06)
_PAD_ON_BAR = np.array([-0.024, 0.0, 0.001])  # m, gripper_link relative to the bar's centre while pushing (measured)
CLEAR_X = 0.05  # m, gripper ahead of the grasp / push point (over the counter) beyond which it backs out first
#   (the pre-shape may leave it ~3 cm ahead: the base parks within 3 cm)
CLEAR_Z = 0.15  # m, gripper_link height above the counter top below which a gripper over it may touch it


def _pose(p, q=Q_TOPDOWN) -> np.ndarray:
    return pose(p, q)


class DrawerLabeller(ScriptLabeller):
    """The clean drawer expert's action at the env's current state, from that state alone (module docstring).

    Args:
        adapter: the :class:`~dt_gym.envs.maniskill.adapter.FetchGymAdapter` of a ``FetchSetTable-OpenDrawer`` /
            ``-CloseDrawer`` env, or a wrapper around it (any reset state; the live scene is read on every call).

    Attributes:
        phase: the phase the latest :meth:`label` inferred (see the module docstring).
    """

    def __init__(self, adapter):
        super().__init__(adapter, DRAWER_SUBTASKS)
        self.opening = self.subtask == "open_drawer"
        L = self.sim.layout
        # the grasp point (open: the fingers round the bar) or push point (close: the front finger pad before it)
        # relative to the handle bar's centre, and the grip the script approaches with (expert_scripts)
        self.offset = np.array([0.0, 0.0, -0.004]) if self.opening else np.array([-(0.5 * L.handle_bar + 0.035),
                                                                                   0.0, 0.0])
        self.grip = HALF if self.opening else CLOSED
        self.above = (np.zeros(3) if self.opening else self.offset) + [0.0, 0.0, 0.1]  # the script's pre-grasp point

    # ------------------------------------------------------------------ state readers
    def _handle(self) -> np.ndarray:
        return np_first(self.sim.handle_pos_world())

    def command(self):
        return self._pull_phase() if self.opening else self._push_phase()

    def _pull_phase(self):
        h, ee = self._handle(), self.motion.ee_pose()
        d = ee[:3] - (h + self.offset)
        gap, speed = self.gap()
        at_bar = abs(d[0]) < 0.02 and abs(d[1]) < 0.02 and -0.016 < d[2] < 0.016
        out = self.joint() > OPENED * self.sim.layout.drawer_travel
        if not out:
            if at_bar and speed < -FINGERS_STILL:
                return self.hold("close", CLOSED)  # the fingers are closing round the bar: let them
            if at_bar and (gap < EMPTY_GAP or (speed > FINGERS_STILL and gap < OPEN_GAP)):
                return self.hold("reopen", HALF)  # closed on nothing: open again before the next try
            if at_bar and gap < OPEN_GAP:
                return self.hold("pull", CLOSED, v=-0.25)  # round the bar: the base backs off, the arm holds
            return self._reach(h, ee) or self.hold("close", CLOSED)
        if at_bar and (gap < OPEN_GAP or speed > FINGERS_STILL):
            return self.hold("release", HALF)  # until the fingers have opened round the bar
        if abs(d[0]) < 0.04 and abs(d[1]) < 0.04 and d[2] < 0.05:  # up off the bar (the script: 8 cm from the grasp)
            target = _pose([ee[0], ee[1], h[2] + self.offset[2] + 0.08 - 0.006], ee[3:])
            cmd = self.first("retract", self.expert.move_ee(target, HALF, tol=0.02, ang_tol=0.2, max_steps=25))
            if cmd is not None:
                return cmd
        return self.rest(HALF)

    def _push_phase(self):
        h, ee = self._handle(), self.motion.ee_pose()
        d = ee[:3] - (h + self.offset)
        shut = self.joint() < SHUT
        # between the descent's end (the pad 3.5 cm before the bar) and contact (the pad on the bar's front)
        pushing = 0.006 < d[0] < 0.03 and abs(d[1]) < 0.02 and abs(d[2]) < 0.012
        if not shut:
            if pushing:  # the base drives the drawer home, the arm holds its joints
                return self.hold("push", CLOSED, v=0.25)
            return self._reach(h, ee) or self.hold("push", CLOSED, v=0.25)
        if -0.02 < d[0] < 0.04 and abs(d[1]) < 0.04 and d[2] < 0.06:  # back and up off the bar
            target = _pose(h + _PAD_ON_BAR + [-0.03, 0.0, 0.08], ee[3:])  # the script: 3 cm back, 8 cm up
            cmd = self.first("retract", self.expert.move_ee(target, CLOSED, tol=0.02, ang_tol=0.2, max_steps=25))
            if cmd is not None:
                return cmd
        return self.rest(CLOSED)

    def _reach(self, h: np.ndarray, ee: np.ndarray):
        """Approach, pre-shape, come above the grasp point and descend to it (the script's first four moves);
        ``None`` once the gripper is at the grasp point."""
        target = _pose(h + self.offset)

        def clear(ee):
            # the gripper over the counter (or in the open drawer), low: a joint-space swing or a drive from here
            # would sweep it through the furniture, so first back it out in a straight line, a little up
            if ee[0] - target[0] > CLEAR_X and ee[2] < self.sim.layout.counter_height + CLEAR_Z:
                return _pose([h[0] - 0.08, ee[1], max(ee[2] + 0.03, h[2] + 0.1)], ee[3:])
            return None

        return self.reach(lambda: target, lambda: _pose(self._handle() + self.above),
                          np.array([h[0] - REACH, h[1], 0.0]), self.grip, tol=0.006 if self.opening else 0.008,
                          clear=clear)


def make_drawer_labeller(adapter) -> DrawerLabeller:
    """The ``make_labeller`` factory of the Fetch drawer subtasks."""
    return DrawerLabeller(adapter)
