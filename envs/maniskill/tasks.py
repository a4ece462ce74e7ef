"""The six MS-HAB ``set_table`` subtasks and MS-HAB's success rule, shared by the real MS-HAB ids and our
synthetic Fetch scene.

The constants and the rule reproduce MS-HAB's ``SequentialTaskEnv`` checks (read from its public source; see
``shared/notes/mshab.md`` section 4), written here from scratch:

* ``ee_rest``: ``||tcp - base * (0.5, 0, 1.25)|| <= 0.05`` (the gripper is back at its carry point);
* ``robot_rest``: pick: ``|qpos[3:-2] - rest| < 0.6`` (torso, head, arm; a grasped object bends the arm);
  open / close: ``|qpos[4:-2] - rest[1:]| < 0.2`` and the torso within 0.01 of rest;
* ``is_static``: every joint speed ``<= 0.2`` and base speed ``<= 0.05``;
* ``cumulative_force_within_limit``: the contact force on the robot (fingers excluded), summed over the
  episode's control steps, stays below 5000 N (pick) or 10000 N (open, close);
* the target condition: pick: the object is grasped (finger contact forces within 30 deg of the closing
  direction); open: joint value above ``qmin + frac * range`` (fridge 0.75, kitchen_counter 0.9); close: below
  ``qmin + 0.01 * range``.

``fail`` is MS-HAB's: the horizon (200 steps) ran out without success, or the force limit was exceeded.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # torch is imported inside success_components: registration imports this module
    import torch

__all__ = [
    "SetTableSubtask",
    "SUBTASKS",
    "SUBTASK_NAMES",
    "get_subtask",
    "EE_REST_POS_WRT_BASE",
    "EE_REST_THRESH",
    "FETCH_REST_QPOS",
    "success_components",
]

EE_REST_POS_WRT_BASE = (0.5, 0.0, 1.25)  # MS-HAB's carry point of the gripper in the base frame (m)
EE_REST_THRESH = 0.05  # m
# Fetch's "rest" keyframe over the 15 sim dofs (root x, y, yaw, torso, head pan, shoulder pan, head tilt,
# shoulder lift, upperarm roll, elbow, forearm roll, wrist flex, wrist roll, r finger, l finger).
FETCH_REST_QPOS = (0.0, 0.0, 0.0, 0.386, 0.0, -0.370, 0.562, -1.032, 0.695, 0.955, -0.1, 2.077, 0.0, 0.015, 0.015)
_REST_TOL_GRASPING = 0.6  # rad / m, pick
_REST_TOL = 0.2  # rad, open / close
_TORSO_TOL = 0.01  # m, open / close
_STATIC_JOINT_SPEED = 0.2  # rad/s or m/s
_STATIC_BASE_SPEED = 0.05  # m/s and rad/s
_CLOSE_FRAC = 0.01


@dataclass(frozen=True)
class SetTableSubtask:
    """One ``set_table`` subtask: what to do, how MS-HAB names it and how our scene initializes it."""

    name: str  # snake-case name, the ``task`` info field (e.g. "pick_apple")
    id_name: str  # CamelCase part of the gym id (e.g. "PickApple")
    kind: str  # "pick", "open" or "close"
    target: str  # MS-HAB target: "013_apple", "024_bowl", "fridge" or "kitchen_counter"
    articulation: str  # the articulation involved: "fridge" or "kitchen_counter"
    instruction: str  # the language instruction
    force_limit: float  # N, MS-HAB's cumulative robot force limit
    open_frac: float  # open: fraction of the joint range to exceed; pick / close: unused (0.0)
    init_opening: tuple[float, float]  # our scene: initial joint value range, as fractions of the joint range
    horizon: int = 200  # control steps (10 s at 20 Hz)

    def __post_init__(self):
        if self.kind not in ("pick", "open", "close"):
            raise ValueError(f"SetTableSubtask {self.name}: kind must be pick/open/close, got {self.kind!r}")
        if self.articulation not in ("fridge", "kitchen_counter"):
            raise ValueError(f"SetTableSubtask {self.name}: unknown articulation {self.articulation!r}")
        lo, hi = self.init_opening
        if not 0.0 <= lo <= hi <= 1.0:
            raise ValueError(f"SetTableSubtask {self.name}: init_opening must satisfy 0 <= lo <= hi <= 1")
        if self.kind == "open" and not 0.0 < self.open_frac < 1.0:
            raise ValueError(f"SetTableSubtask {self.name}: open_frac must be in (0, 1)")
        if self.force_limit <= 0 or self.horizon < 1:
            raise ValueError(f"SetTableSubtask {self.name}: force_limit and horizon must be positive")

    @property
    def mshab_env_id(self) -> str:
        """MS-HAB's env id for this subtask (``PickSubtaskTrain-v0`` ...)."""
        return f"{self.kind.capitalize()}SubtaskTrain-v0"

    @property
    def object_name(self) -> str | None:
        """The movable object the subtask is about (pick: the target; open: the object behind the door or in the
        drawer, as in MS-HAB's open plans; close: none)."""
        if self.kind == "pick":
            return self.target
        if self.kind == "open":
            return "013_apple" if self.articulation == "fridge" else "024_bowl"
        return None


SUBTASKS: dict[str, SetTableSubtask] = {
    s.name: s
    for s in (
        # MS-HAB's pick spawns have the fridge door >= 75% open and the drawer >= 90% open.
        SetTableSubtask("pick_apple", "PickApple", "pick", "013_apple", "fridge",
                        "Pick up the apple from the fridge.", 5000.0, 0.0, (0.85, 1.0)),
        SetTableSubtask("pick_bowl", "PickBowl", "pick", "024_bowl", "kitchen_counter",
                        "Pick up the bowl from the drawer.", 5000.0, 0.0, (0.92, 1.0)),
        SetTableSubtask("open_fridge", "OpenFridge", "open", "fridge", "fridge",
                        "Open the fridge.", 10000.0, 0.75, (0.0, 0.05)),
        SetTableSubtask("close_fridge", "CloseFridge", "close", "fridge", "fridge",
                        "Close the fridge.", 10000.0, 0.0, (0.5, 0.75)),
        SetTableSubtask("open_drawer", "OpenDrawer", "open", "kitchen_counter", "kitchen_counter",
                        "Open the drawer.", 10000.0, 0.9, (0.0, 0.05)),
        SetTableSubtask("close_drawer", "CloseDrawer", "close", "kitchen_counter", "kitchen_counter",
                        "Close the drawer.", 10000.0, 0.0, (0.5, 1.0)),
    )
}
SUBTASK_NAMES: tuple[str, ...] = tuple(SUBTASKS)


def get_subtask(name: str) -> SetTableSubtask:
    """The subtask called ``name`` (``"pick_apple"`` ...); ``ValueError`` naming the choices otherwise."""
    if name not in SUBTASKS:
        raise ValueError(f"unknown set_table subtask {name!r}; choose from {list(SUBTASKS)}")
    return SUBTASKS[name]


def success_components(
    subtask: SetTableSubtask,
    *,
    tcp_pos_world: torch.Tensor,
    ee_rest_world: torch.Tensor,
    robot_qpos: torch.Tensor,
    robot_qvel: torch.Tensor,
    is_grasped: torch.Tensor,
    joint_value: torch.Tensor,
    joint_limits: torch.Tensor,
    cumulative_force: torch.Tensor,
    elapsed_steps: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """MS-HAB's success components for a batch of ``N`` envs (all tensors on one device).

    Args:
        tcp_pos_world: ``(N, 3)`` TCP position (finger midpoint), world frame.
        ee_rest_world: ``(N, 3)`` the carry point ``base * (0.5, 0, 1.25)``, world frame.
        robot_qpos: ``(N, 15)`` Fetch joint values in ManiSkill's active-joint order (root x, y, yaw first).
        robot_qvel: ``(N, 15)`` the matching joint velocities.
        is_grasped: ``(N,)`` bool, the target object (pick) or the handle link (open / close) is grasped.
        joint_value: ``(N,)`` the articulation's active joint value.
        joint_limits: ``(N, 2)`` its ``(qmin, qmax)``.
        cumulative_force: ``(N,)`` summed robot contact force (N).
        elapsed_steps: ``(N,)`` control steps since reset.

    Returns:
        Bool ``(N,)`` tensors: ``success``, ``fail``, ``is_grasped``, ``ee_rest``, ``robot_rest``, ``is_static``,
        ``cumulative_force_within_limit`` and the target condition (``articulation_open`` for open,
        ``articulation_closed`` for close).
    """
    import torch

    rest = torch.as_tensor(FETCH_REST_QPOS, dtype=robot_qpos.dtype, device=robot_qpos.device)
    ee_rest = torch.linalg.norm(tcp_pos_world - ee_rest_world, dim=-1) <= EE_REST_THRESH
    if subtask.kind == "pick":
        robot_rest = torch.all(torch.abs(robot_qpos[:, 3:-2] - rest[3:-2]) < _REST_TOL_GRASPING, dim=-1)
    else:
        robot_rest = torch.all(torch.abs(robot_qpos[:, 4:-2] - rest[4:-2]) < _REST_TOL, dim=-1) & (
            torch.abs(robot_qpos[:, 3] - rest[3]) < _TORSO_TOL)
    # |v| (ManiSkill's Fetch.is_static compares signed velocities, which lets fast backward motion count as static)
    is_static = torch.all(torch.abs(robot_qvel[:, 3:-2]) <= _STATIC_JOINT_SPEED, dim=-1) & torch.all(
        torch.abs(robot_qvel[:, :3]) <= _STATIC_BASE_SPEED, dim=-1)
    within = cumulative_force < subtask.force_limit
    qmin, qmax = joint_limits[:, 0], joint_limits[:, 1]
    out = {"is_grasped": is_grasped.bool(), "ee_rest": ee_rest, "robot_rest": robot_rest, "is_static": is_static,
           "cumulative_force_within_limit": within}
    if subtask.kind == "pick":
        target = out["is_grasped"]
    elif subtask.kind == "open":
        target = out["articulation_open"] = joint_value > qmin + subtask.open_frac * (qmax - qmin)
    else:
        target = out["articulation_closed"] = joint_value < qmin + _CLOSE_FRAC * (qmax - qmin)
    success = target & ee_rest & robot_rest & is_static & within
    out["success"] = success
    out["fail"] = (~within) | ((elapsed_steps >= subtask.horizon) & ~success)
    return out
