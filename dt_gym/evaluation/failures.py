"""Why an episode failed, from the privileged per-step ``info`` the ARX LIFT envs report (``grasped``,
``robot_collision``, ``drawer_opening``), so failure modes can be counted over hundreds of episodes instead of
watched one video at a time (the videos of ``dt-gym eval --video`` show the same episodes for spot checks).

Modes (first match wins):

* pick-and-place: ``missed grasp`` (the fruit was never held), ``dropped`` (held, then let go outside the bowl),
  ``timeout holding`` (still held at the end: carried but never placed);
* open drawer: ``missed handle`` (never held), ``partial pull`` (held, but the drawer never reached the 0.20 m
  success opening), ``released early`` (got past half-way, let go, stopped short);
* close drawer: ``partial push`` (the drawer moved closed by more than 2 cm but not to < 0.02 m), ``no push``;
* any env that reports ManiSkill's pick-and-place signals (``is_grasped``, ``is_obj_placed``; e.g. ``PickCube-v1``
  through :class:`~dt_gym.envs.foreign.ForeignEnvAdapter`): the pick-and-place modes, plus ``placed, not still``
  (the object ends at the goal but the episode did not count: the robot was still moving);
* any task: ``collision`` is counted separately (a robot link touched the scene at some step), as is ``timeout``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["EpisodeTrace", "classify_failure", "FAILURE_MODES"]

FAILURE_MODES = ("missed grasp", "dropped", "timeout holding", "missed handle", "partial pull", "released early",
                 "partial push", "no push", "placed, not still", "other")


@dataclass
class EpisodeTrace:
    """What one episode's ``info`` stream says, accumulated step by step (:meth:`update`)."""

    task: str = ""
    steps: int = 0
    ever_grasped: bool = False
    grasped: bool = False
    collisions: int = 0
    max_opening: float = -np.inf
    start_opening: float | None = None
    opening: float | None = None
    place_task: bool = False  # the env reports ManiSkill's pick-and-place signals
    placed: bool = False

    def update(self, info: dict) -> None:
        self.steps += 1
        self.task = str(info.get("task", self.task))
        self.place_task |= "is_obj_placed" in info
        self.placed = bool(info.get("is_obj_placed", False))
        self.grasped = bool(info.get("grasped", info.get("is_grasped", False)))
        self.ever_grasped |= self.grasped
        self.collisions += int(bool(info.get("robot_collision", False)))
        if "drawer_opening" in info:
            o = float(info["drawer_opening"])
            self.start_opening = o if self.start_opening is None else self.start_opening
            self.opening, self.max_opening = o, max(self.max_opening, o)


def classify_failure(trace: EpisodeTrace, success: bool) -> str:
    """``""`` for a success, else one of :data:`FAILURE_MODES`."""
    if success:
        return ""
    if trace.task == "pick_place" or trace.place_task:
        if not trace.ever_grasped:
            return "missed grasp"
        if trace.placed:
            return "placed, not still"
        return "timeout holding" if trace.grasped else "dropped"
    if trace.task == "open_drawer":
        if not trace.ever_grasped:
            return "missed handle"
        return "released early" if trace.max_opening > 0.10 and not trace.grasped else "partial pull"
    if trace.task == "close_drawer":
        moved = (trace.start_opening or 0.0) - (trace.opening or 0.0)
        return "partial push" if moved > 0.02 else "no push"
    return "other"
