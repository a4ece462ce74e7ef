"""The six subtask scripts of :class:`dt_gym.envs.maniskill.experts.FetchSetTableExpert`.

Each script is a generator of :class:`Command` built from the expert's primitives; it reads the live simulator
state (joint values, handle and object poses) at every step, so it corrects its own tracking errors and the
noise injected by :class:`dt_gym.experts.ExpertNoise`. World frame as in :mod:`dt_gym.envs.maniskill.scene`.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np

from dt_gym.envs.maniskill.motion import ARM_REST, REVERSE_RANGE, Command, rotation
from dt_gym.envs.maniskill.spawn import base_clearance, folded_arm_clearance
from dt_gym.geometry import wrap_angle

if TYPE_CHECKING:  # the expert calls these scripts; they only use its primitives
    from dt_gym.envs.maniskill.experts import FetchSetTableExpert

__all__ = ["SCRIPTS", "base_path", "pose", "door_point", "door_frame", "door_facing_base", "q_door", "Q_TOPDOWN",
           "OPEN", "CLOSED", "HALF", "REACH", "APPLE_REACH", "DOOR_OPEN_TARGET"]

OPEN, CLOSED = 1.0, -1.0
HALF = 1.0 / 3.0  # finger targets 0.03 m: open enough for a 2 cm bar, narrow enough to fit behind it
REACH = 0.6  # m, base centre to a top-down grasp point
APPLE_REACH = 0.7  # m, base centre to the apple
DOOR_OPEN_TARGET = 0.79  # open_fridge pulls the door to this fraction of its range (success: > 0.75)
Q_TOPDOWN = rotation([0, 0, -1], [1, 0, 0])  # approach straight down, fingers close along x


def _np(t) -> np.ndarray:
    return t[0].cpu().numpy().astype(np.float64)


def pose(p, q) -> np.ndarray:
    """World pose ``(7,)``: position ``p`` and quaternion ``q`` (w, x, y, z)."""
    return np.concatenate([np.asarray(p, dtype=np.float64), q])


def _arm_now(ex: FetchSetTableExpert) -> np.ndarray:
    return ex.motion.arm_joints()


def _pose_clear(ex: FetchSetTableExpert, xy: np.ndarray, heading: float) -> float:
    """Clearance margin (m, > 0 is safe) of the base at ``xy`` and of its folded arm pointing along ``heading``."""
    L, sb = ex.sim.layout, ex.sim.scene_builder
    drawer, door = float(sb.counter.qpos[0, 0]), float(sb.fridge.qpos[0, 0])
    return min(base_clearance(L, xy, drawer, door) - 0.33, folded_arm_clearance(L, xy, heading, door) - 0.2)


def _turn_clear(ex, xy, yaw0: float, yaw1: float) -> float:
    return min(_pose_clear(ex, xy, yaw0 + s * wrap_angle(yaw1 - yaw0)) for s in np.linspace(0.0, 1.0, 7))


def _segment_clear(ex, a: np.ndarray, b: np.ndarray, heading: float, arm_free: float = 0.0) -> float:
    """Clearance along the straight drive ``a -> b`` with the robot facing ``heading``; the last ``arm_free`` m are
    checked for the base only (the arm unfolds into the furniture there on purpose)."""
    length = float(np.linalg.norm(b - a))
    L, sb = ex.sim.layout, ex.sim.scene_builder
    drawer, door = float(sb.counter.qpos[0, 0]), float(sb.fridge.qpos[0, 0])
    out = []
    for s in np.linspace(0.0, 1.0, 8):
        p = a + s * (b - a)
        if (1.0 - s) * length < arm_free:
            out.append(base_clearance(L, p, drawer, door) - 0.33)
        else:
            out.append(_pose_clear(ex, p, heading))
    return min(out)


def _robot_heading(direction: float, yaw: float, length: float) -> float:
    """Heading of the base while driving along ``direction`` from heading ``yaw``: it backs up when the target is
    behind and not too far, as :meth:`FetchSetTableExpert.drive_to` does."""
    if abs(wrap_angle(direction - yaw)) > 0.5 * np.pi and length < REVERSE_RANGE:
        return float(wrap_angle(direction + np.pi))
    return direction


def base_path(ex: FetchSetTableExpert, goal: np.ndarray, start: np.ndarray | None = None) -> list[np.ndarray]:
    """Via points from the current base pose (``start``: from this ``(x, y, yaw)`` instead) to ``goal`` (x, y,
    yaw): none, or one staging point chosen so that neither the base nor the folded arm brushes the furniture while
    driving and turning; cheapest such path (distance + turning), else the one with the most clearance."""
    x, y, th = ex.motion.base_se2() if start is None else start
    start, g = np.array([x, y]), goal[:2]
    fwd = np.array([np.cos(goal[2]), np.sin(goal[2])])
    side = np.array([-fwd[1], fwd[0]])
    candidates = [None] + [g - s * fwd + t * side for s in (0.3, 0.5, 0.7, 0.9)
                           for t in (0.0, -0.25, 0.25, -0.5, 0.5)]
    best, best_cost, fallback, fallback_clear = None, np.inf, [], -np.inf
    for via in candidates:
        pts = [start] + ([via] if via is not None else []) + [g]
        yaw, clear, cost = th, np.inf, 0.0
        for i, (a, b) in enumerate(zip(pts[:-1], pts[1:])):
            length = float(np.linalg.norm(b - a))
            direction = float(np.arctan2(*(b - a)[::-1])) if length > 1e-6 else yaw
            heading = _robot_heading(direction, yaw, length) if i < len(pts) - 2 else direction
            if i > 0:  # turning on the spot at a via point (the first turn, at the start, is unavoidable)
                clear = min(clear, _turn_clear(ex, a, yaw, heading))
            last = i == len(pts) - 2
            clear = min(clear, _segment_clear(ex, a, b, heading, arm_free=0.45 if last else 0.0))
            cost += length + 0.3 * abs(wrap_angle(heading - yaw))
            yaw = heading
            if last and length > 0.35:
                # the last turn happens just before arriving, with the arm still folded
                clear = min(clear, _turn_clear(ex, b - 0.3 * (b - a) / length, heading, goal[2]))
        cost += 0.3 * abs(wrap_angle(goal[2] - yaw))
        if clear > 0 and cost < best_cost:
            best, best_cost = pts[1:-1], cost
        if clear > fallback_clear:
            fallback, fallback_clear = pts[1:-1], clear
    return best if best is not None else fallback


def _drive(ex: FetchSetTableExpert, base_goal: np.ndarray, arm: np.ndarray | None, grip: float = OPEN,
           arm_radius: float = np.inf) -> Iterator[Command]:
    """Drive to ``base_goal`` (x, y, yaw) through :func:`base_path`'s via points, pre-shaping the arm to ``arm``
    on the last stretch, then finish the pre-shaping in joint space."""
    for via in base_path(ex, base_goal):
        yield from ex.drive_to(via, None, grip=grip, pos_tol=0.15)
    yield from ex.drive_to(base_goal[:2], base_goal[2], grip=grip, arm=arm, arm_radius=arm_radius)
    if arm is not None:  # finish the pre-shaping in joint space (faster than a Cartesian move)
        yield from ex.move_joints(arm, grip, tol=0.02)


def _retreat_and_rest(ex: FetchSetTableExpert, grip: float, clear: np.ndarray, back_steps: int = 10
                      ) -> Iterator[Command]:
    """Move the gripper by ``clear`` (world, m) off what it touched, then fold the arm to rest while the base backs
    away for ``back_steps`` steps (so the unfolding arm cannot hit the furniture in front), and wait."""
    start = ex.motion.ee_pose()
    yield from ex.move_ee(pose(start[:3] + clear, start[3:]), grip, tol=0.02, ang_tol=0.2, max_steps=10)
    steps = iter(range(10**6))

    def backing() -> tuple[float, float]:
        return (-0.3 if next(steps) < back_steps else 0.0), 0.0

    yield from ex.move_joints(ARM_REST, grip, max_steps=70, base=backing)
    yield from ex.settle(grip)


def _retract_and_rest(ex: FetchSetTableExpert, grip: float, back: np.ndarray, base=None) -> Iterator[Command]:
    """Move the gripper by ``back`` (world, m), fold the arm to rest, wait for the success checks."""
    start = ex.motion.ee_pose()
    yield from ex.move_ee(pose(start[:3] + back, start[3:]), grip, tol=0.02, ang_tol=0.2, max_steps=25, base=base)
    yield from ex.move_joints(ARM_REST, grip, max_steps=60)
    yield from ex.settle(grip)


# ---------------------------------------------------------------------------------------------------- drawer
def _handle(ex: FetchSetTableExpert):
    return lambda: _np(ex.sim.handle_pos_world()) + ex.goal_offset


def open_drawer(ex: FetchSetTableExpert) -> Iterator[Command]:
    sim, L = ex.sim, ex.sim.layout
    handle = _handle(ex)
    h0 = handle()
    base_goal = np.array([h0[0] - REACH, h0[1], 0.0])
    above = pose(h0 + [0, 0, 0.1], Q_TOPDOWN)
    yield from _drive(ex, base_goal, ex.motion.plan(above, base_goal), grip=HALF)
    yield from ex.move_ee(lambda: pose(handle() + [0, 0, 0.1], Q_TOPDOWN), HALF, tol=0.015, ang_tol=0.08)
    yield from ex.move_ee(lambda: pose(handle() - [0, 0, 0.004], Q_TOPDOWN), HALF, tol=0.006, lin_speed=0.25)
    arm = _arm_now(ex)
    yield from ex.hold(5, CLOSED, arm)
    # whole-body pull: the arm holds its joints and the base backs off, dragging the drawer out
    for _ in range(60):
        if float(sim.articulation.qpos[0, 0]) > 0.97 * L.drawer_travel:
            break
        ex.primitive = "pull"
        yield Command(arm=arm, grip=CLOSED, v=-0.25)
    yield from ex.hold(4, HALF, arm)
    yield from _retract_and_rest(ex, HALF, np.array([0.0, 0.0, 0.08]))


def close_drawer(ex: FetchSetTableExpert) -> Iterator[Command]:
    sim, L = ex.sim, ex.sim.layout
    handle = _handle(ex)
    h0 = handle()
    # closed fingers in front of the bar; the side of the front finger pad pushes it
    push = np.array([-(0.5 * L.handle_bar + 0.035), 0.0, 0.0])
    base_goal = np.array([h0[0] - REACH, h0[1], 0.0])
    above = pose(h0 + push + [0, 0, 0.1], Q_TOPDOWN)
    yield from _drive(ex, base_goal, ex.motion.plan(above, base_goal), grip=CLOSED)
    yield from ex.move_ee(lambda: pose(handle() + push + [0, 0, 0.1], Q_TOPDOWN), CLOSED, tol=0.015, ang_tol=0.08)
    yield from ex.move_ee(lambda: pose(handle() + push, Q_TOPDOWN), CLOSED, tol=0.008, lin_speed=0.25)
    arm = _arm_now(ex)
    # whole-body push: the arm holds its joints and the base drives the drawer home
    for _ in range(80):
        if float(sim.articulation.qpos[0, 0]) < 0.002:
            break
        ex.primitive = "push"
        yield Command(arm=arm, grip=CLOSED, v=0.25)
    yield from ex.hold(2, CLOSED, arm)
    yield from _retract_and_rest(ex, CLOSED, np.array([-0.03, 0.0, 0.08]))


# ---------------------------------------------------------------------------------------------------- picks
def pick_bowl(ex: FetchSetTableExpert) -> Iterator[Command]:
    sim, L = ex.sim, ex.sim.layout
    bowl = _np(sim.scene_builder.bowl.pose.raw_pose)
    rim_top = bowl[2] + L.bowl_height
    grasp = np.array([bowl[0] - L.bowl_radius + 0.004, bowl[1], rim_top - 0.004]) + ex.goal_offset
    base_goal = np.array([grasp[0] - REACH, grasp[1], 0.0])
    above = pose(grasp + [0, 0, 0.12], Q_TOPDOWN)
    yield from _drive(ex, base_goal, ex.motion.plan(above, base_goal))
    yield from ex.move_ee(above, OPEN, tol=0.015, ang_tol=0.08)
    yield from ex.move_ee(pose(grasp, Q_TOPDOWN), OPEN, tol=0.006, lin_speed=0.25)
    yield from ex.hold(6, CLOSED)
    lift = ex.motion.ee_pose()
    yield from ex.move_ee(pose(lift[:3] + [0, 0, 0.15], lift[3:]), CLOSED, tol=0.02, ang_tol=0.2, max_steps=25)
    yield from ex.move_joints(ARM_REST, CLOSED, max_steps=60)
    yield from ex.settle(CLOSED)


def pick_apple(ex: FetchSetTableExpert) -> Iterator[Command]:
    sim, L = ex.sim, ex.sim.layout
    apple = _np(sim.scene_builder.apple.pose.raw_pose)[:3] + ex.goal_offset
    door = float(sim.scene_builder.fridge.qpos[0, 0])
    # top-down into the compartment (the folded arm's wrist already points down: a short reconfiguration),
    # approaching along the line from where the robot stands (no turn next to the fridge), turned away from the
    # open door when the door would be in the way
    start = ex.motion.base_se2()[:2]
    direct = float(np.clip(np.arctan2(*(apple[:2] - start)[::-1]), -0.5, 0.3))
    for yaw in direct + np.array([0.0, -0.15, -0.3, -0.45, 0.15]):
        base_xy = apple[:2] - APPLE_REACH * np.array([np.cos(yaw), np.sin(yaw)])
        if base_clearance(L, base_xy, 0.0, door) > 0.36:
            break
    base_goal = np.array([base_xy[0], base_xy[1], yaw])
    q_grasp = rotation([0, 0, -1], [np.cos(yaw), np.sin(yaw), 0])
    grasp = apple + [0, 0, 0.005]
    above = pose(grasp + [0, 0, 0.12], q_grasp)
    yield from _drive(ex, base_goal, ex.motion.plan(above, base_goal))
    yield from ex.move_ee(above, OPEN, tol=0.015, ang_tol=0.08)
    yield from ex.move_ee(pose(grasp, q_grasp), OPEN, tol=0.006, lin_speed=0.25)
    yield from ex.hold(6, CLOSED)
    lift = ex.motion.ee_pose()
    yield from ex.move_ee(pose(lift[:3] + [0, 0, 0.1], lift[3:]), CLOSED, tol=0.015, ang_tol=0.2, max_steps=12)
    # whole-body retreat: the base backs out of the fridge while the arm folds
    yield from _retreat_and_rest(ex, CLOSED, np.zeros(3))


# ---------------------------------------------------------------------------------------------------- fridge
def _door(ex: FetchSetTableExpert) -> float:
    return float(ex.sim.articulation.qpos[0, 0])


def door_point(ex: FetchSetTableExpert, x_d: float, y_d: float, z: float, angle: float | None = None) -> np.ndarray:
    """World point at door-frame coordinates (``x_d`` along the inner normal, ``y_d`` from the hinge along the
    door) for door ``angle`` (default: the current one)."""
    L = ex.sim.layout
    a = _door(ex) if angle is None else angle
    c, s = np.cos(a), np.sin(a)
    h = L.door_hinge
    return np.array([h[0] + c * x_d - s * y_d, h[1] + s * x_d + c * y_d, z]) + ex.goal_offset


def door_frame(ex: FetchSetTableExpert, p: np.ndarray, angle: float) -> np.ndarray:
    """:func:`door_point`'s inverse: the door-frame coordinates ``(x_d, y_d, z)`` of world point ``p`` for door
    ``angle``."""
    c, s = np.cos(angle), np.sin(angle)
    d = np.asarray(p[:2], dtype=np.float64) - ex.goal_offset[:2] - ex.sim.layout.door_hinge
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], p[2] - ex.goal_offset[2]])


def q_door(angle: float) -> np.ndarray:
    """Top-down gripper with the fingers closing along the door's normal at ``angle``."""
    return rotation([0, 0, -1], [np.cos(angle), np.sin(angle), 0])


def door_facing_base(ex: FetchSetTableExpert, point: np.ndarray, angle: float, reach: float,
                     spread: float = 0.5, start: np.ndarray | None = None) -> np.ndarray:
    """Base pose ``reach`` m from ``point`` on the door's outer side, facing it along the line from where the robot
    stands (``start``: from this xy instead; no turn next to the door) but at most ``spread`` rad off the door's
    normal."""
    start = ex.motion.base_se2()[:2] if start is None else np.asarray(start, dtype=np.float64)
    direct = float(np.arctan2(*(point[:2] - start)[::-1]))
    yaw = angle + float(np.clip(wrap_angle(direct - angle), -spread, spread))
    xy = point[:2] - reach * np.array([np.cos(yaw), np.sin(yaw)])
    return np.array([xy[0], xy[1], yaw])


def open_fridge(ex: FetchSetTableExpert) -> Iterator[Command]:
    L = ex.sim.layout
    max_a = L.door_max_angle
    bar_x = -(0.5 * L.wall + L.handle_standoff)
    th0 = _door(ex)
    handle = door_point(ex, bar_x, L.door_radius, L.door_handle_z - 0.004, th0)
    base_goal = door_facing_base(ex, handle, th0, REACH, spread=0.0)
    above = pose(handle + [0, 0, 0.1], q_door(th0))
    yield from _drive(ex, base_goal, ex.motion.plan(above, base_goal), grip=HALF)
    yield from ex.move_ee(lambda: pose(door_point(ex, bar_x, L.door_radius, L.door_handle_z + 0.1),
                                        q_door(_door(ex))), HALF, tol=0.015, ang_tol=0.08)
    yield from ex.move_ee(lambda: pose(door_point(ex, bar_x, L.door_radius, L.door_handle_z - 0.004),
                                        q_door(_door(ex))), HALF, tol=0.006, lin_speed=0.25)
    yield from ex.hold(5, CLOSED)
    # pull the handle round the hinge (the target leads the door) past the success threshold while the base backs
    # off and turns to keep the handle within reach (the door may brush the elbow near the end: a small force)
    pull_to = DOOR_OPEN_TARGET * max_a

    def pulled():
        a = min(_door(ex) + 0.25, pull_to + 0.05)
        return pose(door_point(ex, bar_x, L.door_radius, L.door_handle_z - 0.004, a), q_door(a))

    yield from ex.track(pulled, CLOSED, done=lambda: _door(ex) > pull_to, max_steps=100, lin_speed=0.5)
    yield from ex.hold(3, HALF)
    # let go: up off the bar and out past the door's free edge, so folding the arm cannot drag the door back
    a = _door(ex)
    z_up = L.door_handle_z + 0.1
    for y_d in (L.door_radius, L.fridge_width + 0.15):
        yield from ex.move_ee(pose(door_point(ex, bar_x, y_d, z_up, a), q_door(a)), HALF, tol=0.03, ang_tol=0.3,
                              max_steps=12, lin_speed=0.6)
    yield from _retreat_and_rest(ex, HALF, np.zeros(3))


def close_fridge(ex: FetchSetTableExpert) -> Iterator[Command]:
    L = ex.sim.layout
    side = -(0.5 * L.wall + 0.04)  # outer side; the closed finger pad touches the door face
    z_push = L.door_handle_z + 0.1
    y_push = L.door_radius + 0.05
    th0 = _door(ex)
    start = door_point(ex, side, y_push, z_push, th0)
    base_goal = door_facing_base(ex, start, th0, REACH)
    above = pose(start + [0, 0, 0.08], q_door(th0))
    yield from _drive(ex, base_goal, ex.motion.plan(above, base_goal), grip=CLOSED)
    yield from ex.move_ee(lambda: pose(door_point(ex, side, y_push, z_push + 0.08), q_door(_door(ex))), CLOSED,
                          tol=0.015, ang_tol=0.08)
    yield from ex.move_ee(lambda: pose(door_point(ex, side, y_push, z_push), q_door(_door(ex))), CLOSED,
                          tol=0.01, lin_speed=0.25)
    closed = 0.004 * L.door_max_angle

    def pushed():
        a = max(_door(ex) - 0.15, -0.02)
        return pose(door_point(ex, side + 0.015, y_push, z_push, a), q_door(max(a, 0.0)))

    yield from ex.track(pushed, CLOSED, done=lambda: _door(ex) < closed, max_steps=90)
    yield from _retreat_and_rest(ex, CLOSED, np.array([-0.06, 0.0, 0.05]))


SCRIPTS = {f.__name__: f for f in (open_drawer, close_drawer, pick_bowl, pick_apple, open_fridge, close_fridge)}
