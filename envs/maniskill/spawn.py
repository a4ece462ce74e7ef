"""Per-episode randomization of the synthetic set-table scene: articulation state, object placement and the
robot's spawn pose, drawn from one seeded ``numpy`` generator (same seed -> same episode).

This plays the role of MS-HAB's ``spawn_data.pt`` (pre-sampled robot poses, articulation states and object poses
per subtask): the robot starts 0.8-1.3 m from its target, roughly facing it, so every subtask starts with base
motion, as MS-HAB's RL demonstrations do. Poses are in the world frame (``SetTableLayout``'s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dt_gym.envs.maniskill.scene import SetTableLayout
from dt_gym.envs.maniskill.tasks import SetTableSubtask

__all__ = ["SpawnConfig", "EpisodeInit", "sample_episode", "base_clearance", "fridge_clearance", "folded_arm_clearance"]


@dataclass(frozen=True)
class SpawnConfig:
    """Ranges of the per-episode randomization (metres, radians)."""

    distance: tuple[float, float] = (0.8, 1.3)  # robot base centre to the subtask's anchor point (xy)
    bearing: float = 0.7  # max angle between (anchor -> robot) and the furniture's outward normal
    yaw_noise: float = 0.6  # max deviation of the robot heading from "facing the anchor"
    clearance: float = 0.42  # min distance from the base centre to any furniture (Fetch's base radius ~0.3)
    arm_clearance: float = 0.22  # min distance from the folded (rest) arm to the fridge or its door
    apple_x: tuple[float, float] = (0.1, 0.22)  # apple centre, depth behind the fridge front
    apple_dy: float = 0.1  # apple centre, max |y - fridge_y|
    bowl_u: tuple[float, float] = (0.17, 0.3)  # bowl centre, distance behind the drawer's front plate
    bowl_dy: float = 0.1  # bowl centre, max |y - counter_y|
    max_tries: int = 500  # rejection-sampling attempts for a collision-free robot pose

    def __post_init__(self):
        for name in ("distance", "apple_x", "bowl_u"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"SpawnConfig.{name} must be (lo, hi) with 0 <= lo <= hi, got {(lo, hi)}")
        for name in ("bearing", "yaw_noise", "clearance", "arm_clearance", "apple_dy", "bowl_dy"):
            if getattr(self, name) < 0:
                raise ValueError(f"SpawnConfig.{name} must be >= 0")
        if self.max_tries < 1:
            raise ValueError("SpawnConfig.max_tries must be >= 1")


@dataclass(frozen=True)
class EpisodeInit:
    """Everything random about one episode (world frame)."""

    drawer: float  # drawer opening (m)
    door: float  # fridge door angle (rad)
    apple_pos: tuple[float, float, float]  # apple centre
    bowl_pos: tuple[float, float, float]  # bowl origin (bottom centre)
    bowl_yaw: float  # bowl rotation about z
    robot_xy: tuple[float, float]  # robot base position
    robot_yaw: float  # robot heading


def nearest_on_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The point of the segment ``a -> b`` nearest to ``p`` (any dimension: positions, joint vectors)."""
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0)
    return a + t * ab


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(p - nearest_on_segment(p, a, b)))


def _box_distance(p: np.ndarray, lo: tuple[float, float], hi: tuple[float, float]) -> float:
    d = np.maximum(np.maximum(np.asarray(lo) - p, p - np.asarray(hi)), 0.0)
    return float(np.linalg.norm(d))


def fridge_clearance(layout: SetTableLayout, xy, door: float) -> float:
    """Distance (m) from a point ``xy`` to the fridge body or its door (the furniture taller than the folded arm)."""
    L, p = layout, np.asarray(xy, dtype=np.float64)
    hinge = L.door_hinge
    free_edge = hinge + L.fridge_width * np.array([-np.sin(door), np.cos(door)])
    hw = 0.5 * L.fridge_width
    body = _box_distance(p, (-L.wall, L.fridge_y - hw), (L.fridge_depth, L.fridge_y + hw))
    return min(body, _segment_distance(p, hinge, free_edge), float(np.linalg.norm(p - L.door_handle(door)[:2])))


FOLDED_ARM_REACH = (0.3, 0.5, 0.72)  # m ahead of the base centre: points on Fetch's rest-pose arm (1.2-1.6 m high)


def folded_arm_clearance(layout: SetTableLayout, xy, yaw: float, door: float) -> float:
    """Distance (m) from Fetch's folded (rest-pose) arm, for a base at ``xy`` heading ``yaw``, to the fridge and its
    door (the counter is lower than the folded arm)."""
    p, u = np.asarray(xy, dtype=np.float64), np.array([np.cos(yaw), np.sin(yaw)])
    return min(fridge_clearance(layout, p + r * u, door) for r in FOLDED_ARM_REACH)


def base_clearance(layout: SetTableLayout, xy, drawer: float, door: float) -> float:
    """Distance (m) from a base centre ``xy`` to the nearest furniture: counter, opened drawer, fridge, door."""
    L, p = layout, np.asarray(xy, dtype=np.float64)
    hw_c = 0.5 * L.counter_width
    dists = [
        _box_distance(p, (0.0, L.counter_y - hw_c), (L.counter_depth, L.counter_y + hw_c)),
        _box_distance(p, (-drawer - L.handle_standoff - 0.01, L.counter_y - 0.5 * L.drawer_width),
                      (0.0, L.counter_y + 0.5 * L.drawer_width)),
        fridge_clearance(L, p, door),
    ]
    return min(dists)


def _anchor(subtask: SetTableSubtask, layout: SetTableLayout, drawer: float, door: float, apple, bowl
            ) -> tuple[np.ndarray, float]:
    """The point the robot spawns around and the direction (yaw) from it towards the free floor."""
    if subtask.name == "pick_apple":
        return np.asarray(apple[:2]), np.pi
    if subtask.name == "pick_bowl":
        return np.asarray(bowl[:2]), np.pi
    if subtask.articulation == "kitchen_counter":
        return layout.drawer_handle_closed[:2] - np.array([drawer, 0.0]), np.pi
    if subtask.kind == "close":
        # where the robot pushes the open door shut: its outer face near the handle; spawn along the outer normal
        point = layout.door_hinge + layout.door_radius * np.array([-np.sin(door), np.cos(door)])
        return point, door + np.pi
    return layout.door_handle(door)[:2], np.pi


def sample_episode(subtask: SetTableSubtask, layout: SetTableLayout, spawn: SpawnConfig,
                   rng: np.random.RandomState) -> EpisodeInit:
    """Draw one episode's initial state for ``subtask`` from ``rng``.

    Raises:
        RuntimeError: no collision-free robot pose was found in ``spawn.max_tries`` attempts (a layout / spawn
            configuration that leaves no room in front of the furniture).
    """
    lo, hi = subtask.init_opening
    frac = rng.uniform(lo, hi)
    drawer = frac * layout.drawer_travel if subtask.articulation == "kitchen_counter" else 0.0
    door = frac * layout.door_max_angle if subtask.articulation == "fridge" else 0.0
    apple = (rng.uniform(*spawn.apple_x), layout.fridge_y + rng.uniform(-spawn.apple_dy, spawn.apple_dy),
             layout.shelf_z + layout.wall + layout.apple_radius + 1e-3)
    bowl = (-drawer + rng.uniform(*spawn.bowl_u), layout.counter_y + rng.uniform(-spawn.bowl_dy, spawn.bowl_dy),
            layout.drawer_z + layout.wall + 1e-3)
    bowl_yaw = rng.uniform(-np.pi, np.pi)
    anchor, outward = _anchor(subtask, layout, drawer, door, apple, bowl)
    for _ in range(spawn.max_tries):
        r = rng.uniform(*spawn.distance)
        bearing = outward + rng.uniform(-spawn.bearing, spawn.bearing)  # around the way the furniture faces
        xy = anchor + r * np.array([np.cos(bearing), np.sin(bearing)])
        if base_clearance(layout, xy, drawer, door) < spawn.clearance:
            continue
        # pick from the fridge: start outside the open door's sweep and on its open side, not behind the door
        if subtask.name == "pick_apple" and (np.linalg.norm(xy - layout.door_hinge) < layout.fridge_width + 0.35
                                             or xy[1] < layout.door_hinge[1] + 0.25):
            continue
        to_anchor = anchor - xy
        yaw = float(np.arctan2(to_anchor[1], to_anchor[0]) + rng.uniform(-spawn.yaw_noise, spawn.yaw_noise))
        # the folded arm reaches ~0.7 m ahead at 1.2-1.6 m height: keep it off the fridge and its door
        if folded_arm_clearance(layout, xy, yaw, door) < spawn.arm_clearance:
            continue
        return EpisodeInit(drawer=float(drawer), door=float(door), apple_pos=tuple(map(float, apple)),
                           bowl_pos=tuple(map(float, bowl)), bowl_yaw=float(bowl_yaw),
                           robot_xy=(float(xy[0]), float(xy[1])), robot_yaw=yaw)
    raise RuntimeError(f"sample_episode({subtask.name}): no collision-free robot spawn in {spawn.max_tries} tries; "
                       f"relax SpawnConfig.clearance / distance or change the layout")
