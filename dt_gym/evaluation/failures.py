"""Why an episode failed, from the privileged per-step ``info`` the envs report (ARX LIFT: ``grasped``,
``robot_collision``, ``drawer_opening``; the Fetch set-table scene: ``is_grasped``, ``articulation_qpos``,
``cumulative_force_within_limit``), so failure modes can be counted over hundreds of episodes instead of
watched one video at a time (the videos of ``dt-gym eval --video`` show the same episodes for spot checks).

Modes (first match wins):

* any task that reports MS-HAB's force budget (the Fetch scene): ``force limit`` (the robot's summed contact force
  passed the subtask's limit, after which MS-HAB's success can no longer hold); then, where it reports MS-HAB's
  target flags (``articulation_open`` / ``articulation_closed``), ``not at rest`` (the drawer or door ended where
  the subtask wants it, but the robot did not return to rest and stand still, which MS-HAB's success also needs);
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

__all__ = ["EpisodeTrace", "classify_failure", "FAILURE_MODES", "count_failures", "format_failures"]

FAILURE_MODES = ("force limit", "missed grasp", "dropped", "timeout holding", "missed handle", "partial pull",
                 "released early", "partial push", "no push", "placed, not still", "not at rest", "other")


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
    force_exceeded: bool = False  # MS-HAB's cumulative force limit was passed at some step
    target_reached: bool = False  # MS-HAB's articulation target flag at the last step

    def update(self, info: dict) -> None:
        self.steps += 1
        self.task = str(info.get("task", self.task))
        self.place_task |= "is_obj_placed" in info
        self.placed = bool(info.get("is_obj_placed", False))
        self.grasped = bool(info.get("grasped", info.get("is_grasped", False)))
        self.ever_grasped |= self.grasped
        self.collisions += int(bool(info.get("robot_collision", False)))
        self.force_exceeded |= info.get("cumulative_force_within_limit", True) is False
        self.target_reached = bool(info.get("articulation_open", info.get("articulation_closed", False)))
        # the Fetch scene reports its articulation's joint value (the drawer's, in metres, on the drawer subtasks)
        opening = info.get("drawer_opening", info.get("articulation_qpos") if "drawer" in self.task else None)
        if opening is not None:
            o = float(opening)
            self.start_opening = o if self.start_opening is None else self.start_opening
            self.opening, self.max_opening = o, max(self.max_opening, o)


def classify_failure(trace: EpisodeTrace, success: bool) -> str:
    """``""`` for a success, else one of :data:`FAILURE_MODES`."""
    if success:
        return ""
    if trace.force_exceeded:
        return "force limit"
    if trace.target_reached:
        return "not at rest"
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


def count_failures(episodes) -> dict[str, int]:
    """``{failure mode: count}`` over per-episode records ``{"success", "failure"}`` that failed (an empty mode
    counts as ``"other"``)."""
    counts: dict[str, int] = {}
    for e in episodes:
        if not e["success"]:
            mode = e["failure"] or "other"
            counts[mode] = counts.get(mode, 0) + 1
    return counts


def format_failures(counts: dict[str, int]) -> str:
    """``"missed grasp 7, dropped 1"``: most frequent first, ties by name; ``"-"`` for none."""
    return ", ".join(f"{m} {v}" for m, v in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))) or "-"
