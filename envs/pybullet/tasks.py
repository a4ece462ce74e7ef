"""The ARX LIFT tasks: scene layout randomisation, success, instruction and task-specific ``info``.

Every task needs base motion during manipulation because the arm workspace is small (top-down grasps reach
x = 0.30-0.50 m in front of the base, the drawer handle 0.35-0.75 m): the fruit and the bowl are 0.35-0.55 m
apart along the table, and the drawer travels 0.18-0.30 m.

Layouts follow the probe's "nominal randomisation" (world frame, metres / radians): robot start
``x, y, yaw ~ U(+-0.15), U(+-0.3), U(+-0.3)``, lift ``U(0.05, 0.2)`` (``U(0, 0.2)`` for drawers); table
``x ~ 1.05 + U(+-0.05)``; fruit 12-22 cm behind the table edge; bowl 0.35-0.55 m to the side, both kept where
the chassis stays clear of the table legs; cabinet ``x ~ 1.45 + U(+-0.1)``, ``y ~ U(+-0.25)``,
``yaw ~ U(+-0.25)``, drawer friction drawn from the realism range; close-task opening ``U(0.18, 0.30)``.
"""

from __future__ import annotations

import abc

import numpy as np

from dt_gym.envs.pybullet.client import SimClient
from dt_gym.envs.pybullet.objects import (
    BOWL_INNER_RADIUS,
    FRUITS,
    TABLE_SIZE,
    Cabinet,
    FruitSpec,
    add_bowl,
    add_fruit,
    add_table,
)
from dt_gym.envs.pybullet.robot import ArxLiftRobot, RealismConfig
from dt_gym.envs.pybullet.urdf_builder import ARM_MOUNT

__all__ = ["Task", "PickPlaceTask", "OpenDrawerTask", "CloseDrawerTask", "TASKS", "make_task", "RobotStart"]

ARM_START = np.array([0.0, 0.3, 0.4, 0.0, 0.0, 0.0])  # a tucked arm posture clear of the table and cabinet
RobotStart = tuple[np.ndarray, float, np.ndarray]  # (base pose (3,) world, lift (m), arm joints (6,))


class Task(abc.ABC):
    """One task in one world: builds its objects, samples the robot start, judges success.

    Args:
        sim: the physics client (world already reset, floor and robot loaded).
        robot: the robot.
        realism: knobs the task draws from (drawer friction).
    """

    name: str = ""  # "pick_place" | "open_drawer" | "close_drawer" (info["task"])
    settle_steps: int = 30  # physics steps to let objects come to rest after the layout is built

    def __init__(self, sim: SimClient, robot: ArxLiftRobot, realism: RealismConfig):
        self.sim, self.robot, self.realism = sim, robot, realism

    @abc.abstractmethod
    def build(self, rng: np.random.Generator) -> RobotStart:
        """Create and place the task's objects; return the robot start configuration."""

    @abc.abstractmethod
    def is_success(self) -> bool:
        """Whether the current physics state solves the task."""

    @property
    @abc.abstractmethod
    def instruction(self) -> str:
        """The language instruction of the episode."""

    @abc.abstractmethod
    def scene_bodies(self) -> list[int]:
        """Bodies a non-finger robot link must not touch (for ``info["robot_collision"]``)."""

    @abc.abstractmethod
    def grasp_body(self) -> tuple[int, int | None]:
        """``(body, link or None)`` that counts as grasped when both fingers touch it."""

    def privileged_points(self) -> dict[str, np.ndarray]:
        """World-frame quantities a state-only policy may read (what the cameras would have to see): ``fruit``,
        ``bowl`` (pick-and-place; ``(3,)`` positions), ``handle`` ``(3,)``, ``normal`` ``(3,)`` (the drawer's
        outward direction) and ``opening`` ``(1,)`` (drawers). A task gives the keys it has."""
        return {}

    def info(self) -> dict:
        """Task-specific ``info`` entries: ``grasped``, ``robot_collision`` and what the task adds."""
        r = self.robot
        body, link = self.grasp_body()
        touching = {rl for rl, ol in r.contacts(body) if link is None or ol == link}
        collision = any(rl not in r.finger_links for b in self.scene_bodies() for rl, _ in r.contacts(b))
        return {"grasped": bool(r.finger_links <= touching), "robot_collision": bool(collision)}

    def _sample_robot_start(self, rng: np.random.Generator, lift_range: tuple[float, float]) -> RobotStart:
        base = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)])
        return base, float(rng.uniform(*lift_range)), ARM_START.copy()


class PickPlaceTask(Task):
    """Pick a fruit from the table and put it in the bowl.

    Args:
        fruit: one of :data:`dt_gym.envs.pybullet.objects.FRUITS`, or ``None`` for a random fruit per episode.

    Success (paper's fruit pick-and-place): the fruit rests within 9 cm (xy) of the bowl centre, lower than
    8 cm above the bowl base, and touches no robot link.
    """

    name = "pick_place"
    settle_steps = 60
    success_radius = 0.9 * BOWL_INNER_RADIUS  # m, fruit centre to bowl centre in xy
    success_height = 0.08  # m, fruit centre above the bowl base

    def __init__(self, sim: SimClient, robot: ArxLiftRobot, realism: RealismConfig, fruit: str | None = None):
        super().__init__(sim, robot, realism)
        if fruit is not None and fruit not in FRUITS:
            raise ValueError(f"PickPlaceTask: unknown fruit {fruit!r}; choose from {sorted(FRUITS)} or None")
        self.fruit_choice = fruit
        self.fruit: FruitSpec = FRUITS[fruit or "apple"]

    def build(self, rng: np.random.Generator) -> RobotStart:
        self.fruit = FRUITS[self.fruit_choice or rng.choice(sorted(FRUITS))]
        depth, width, height = TABLE_SIZE
        table_x = 1.05 + rng.uniform(-0.05, 0.05)
        self.table = add_table(self.sim, (table_x, 0.0))
        self.table_height = height
        edge = table_x - depth / 2
        # The base stands at (object_y - ARM_Y); keep the 0.44 m wide chassis clear of the legs at |y| = 0.76.
        arm_y = ARM_MOUNT[1]
        y_lo, y_hi = -0.5 + max(arm_y, 0.0), 0.5 + min(arm_y, 0.0)
        fy = rng.uniform(-0.45, 0.45)
        by = fy + rng.choice([-1.0, 1.0]) * rng.uniform(0.35, 0.55)
        if not y_lo <= by <= y_hi:
            by = fy - np.sign(by - fy) * rng.uniform(0.35, 0.55)
        by, fy = float(np.clip(by, y_lo, y_hi)), float(np.clip(fy, y_lo, y_hi))
        fruit_xyz = (edge + rng.uniform(0.12, 0.22), fy, height)
        self.bowl_position = np.array([edge + rng.uniform(0.15, 0.22), by, height])
        self.fruit_body = add_fruit(self.sim, self.fruit.name, fruit_xyz)
        self.bowl = add_bowl(self.sim, self.bowl_position)
        return self._sample_robot_start(rng, (0.05, 0.2))

    def fruit_position(self) -> np.ndarray:
        """``(3,)`` world position of the fruit's base frame (centre of its main sphere)."""
        return np.asarray(self.sim.p.getBasePositionAndOrientation(self.fruit_body)[0])

    def is_success(self) -> bool:
        f = self.fruit_position()
        in_bowl = np.hypot(*(f[:2] - self.bowl_position[:2])) < self.success_radius
        low = f[2] < self.bowl_position[2] + self.success_height
        return bool(in_bowl and low and not self.robot.contacts(self.fruit_body))

    @property
    def instruction(self) -> str:
        return f"put the {self.fruit.name} in the bowl"

    def scene_bodies(self) -> list[int]:
        return [self.table, self.bowl, self.fruit_body]

    def privileged_points(self) -> dict[str, np.ndarray]:
        return {"fruit": self.fruit_position(), "bowl": np.asarray(self.bowl_position, float)}

    def grasp_body(self) -> tuple[int, int | None]:
        return self.fruit_body, None

    def info(self) -> dict:
        return {**super().info(), "fruit": self.fruit.name}


class _DrawerTask(Task):
    """Shared layout of the drawer tasks: a cabinet in front of the robot, drawer friction randomised."""

    initial_opening: tuple[float, float] = (0.0, 0.0)  # range of the drawer opening at reset (m)

    def build(self, rng: np.random.Generator) -> RobotStart:
        yaw = rng.uniform(-0.25, 0.25)  # the cabinet front (its -x axis) faces the robot, which starts at -x
        position = (1.45 + rng.uniform(-0.1, 0.1), rng.uniform(-0.25, 0.25), 0.0)
        friction = rng.uniform(self.realism.drawer_friction_min, self.realism.drawer_friction_max)
        self.cabinet = Cabinet(self.sim, position, yaw, rng.uniform(*self.initial_opening), friction)
        self.sim.register_state(f"task:{self.name}", self._get_state, self._set_state)
        return self._sample_robot_start(rng, (0.0, 0.2))

    # snapshot hooks (bound methods: the client holds them weakly, a lambda over self would be a reference cycle)
    def _get_state(self) -> None:
        return None

    def _set_state(self, _state) -> None:
        self.cabinet.apply_friction()  # re-apply the velocity motor that models the drawer friction after a restore

    def scene_bodies(self) -> list[int]:
        return [self.cabinet.id]

    def privileged_points(self) -> dict[str, np.ndarray]:
        return {"handle": self.cabinet.handle_pose()[:3], "normal": self.cabinet.outward_normal(),
                "opening": np.array([self.cabinet.opening])}

    def grasp_body(self) -> tuple[int, int | None]:
        return self.cabinet.id, self.cabinet.drawer_joint  # the handle is geometry of the drawer link

    def info(self) -> dict:
        return {**super().info(), "drawer_opening": self.cabinet.opening}


class OpenDrawerTask(_DrawerTask):
    """Grasp the handle of a closed drawer and pull it open. Success: opening > 0.20 m (80 % of 0.25 m)."""

    name = "open_drawer"
    initial_opening = (0.0, 0.0)
    target_opening = 0.25  # m, where the expert pulls to

    def is_success(self) -> bool:
        return self.cabinet.opening > 0.8 * self.target_opening

    @property
    def instruction(self) -> str:
        return "open the drawer"


class CloseDrawerTask(_DrawerTask):
    """Grasp the handle of an open drawer (0.18-0.30 m) and push it closed. Success: opening < 0.02 m."""

    name = "close_drawer"
    initial_opening = (0.18, 0.30)

    def is_success(self) -> bool:
        return self.cabinet.opening < 0.02

    @property
    def instruction(self) -> str:
        return "close the drawer"


TASKS: dict[str, type[Task]] = {t.name: t for t in (PickPlaceTask, OpenDrawerTask, CloseDrawerTask)}


def make_task(name: str, sim: SimClient, robot: ArxLiftRobot, realism: RealismConfig, fruit: str | None) -> Task:
    """Instantiate task ``name`` (``fruit`` only applies to ``"pick_place"``)."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; choose from {sorted(TASKS)}")
    if name == "pick_place":
        return PickPlaceTask(sim, robot, realism, fruit)
    if fruit is not None:
        raise ValueError(f"fruit={fruit!r} only applies to the pick_place task, not {name!r}")
    return TASKS[name](sim, robot, realism)
