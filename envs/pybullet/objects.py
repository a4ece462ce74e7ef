"""Scene objects for the ARX LIFT tasks: floor, table, fruits, bowl (procedural primitives) and the drawer
cabinet (generated URDF, see :mod:`dt_gym.envs.pybullet.urdf_builder`).

pybullet_data ships no fruit, bowl or articulated furniture, so everything here is built from spheres, boxes
and cylinders. All positions are world-frame metres; poses are ``[x, y, z, qw, qx, qy, qz]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet

from dt_gym.embodiment import ARX_LIFT
from dt_gym.envs.pybullet.client import SimClient
from dt_gym.envs.pybullet.urdf_builder import CABINET_FILE
from dt_gym.geometry import quat_apply, quat_from_yaw, quat_to_xyzw

__all__ = [
    "FruitSpec",
    "FRUITS",
    "TABLE_SIZE",
    "BOWL_INNER_RADIUS",
    "BOWL_WALL_HEIGHT",
    "add_floor",
    "add_table",
    "add_fruit",
    "add_bowl",
    "Cabinet",
]

TABLE_SIZE = (0.6, 1.6, 0.72)  # depth (x), width (y), height (m); legs 4 cm in from the corners
BOWL_INNER_RADIUS = 0.10  # m
BOWL_WALL_HEIGHT = 0.05  # m


@dataclass(frozen=True)
class FruitSpec:
    """A fruit as a compound of spheres. Diameters stay below the 0.088 m gripper stroke."""

    name: str  # "apple", "orange", "pear", "mangosteen"
    spheres: tuple[tuple[float, float], ...]  # (radius, z offset of the centre from the base frame) per sphere
    rgba: tuple[float, float, float, float]  # colour
    mass: float  # kg

    @property
    def radius(self) -> float:
        """Radius of the main (lowest) sphere: the base frame sits this high above the surface."""
        return self.spheres[0][0]


FRUITS: dict[str, FruitSpec] = {
    f.name: f
    for f in (
        FruitSpec("apple", ((0.034, 0.0),), (0.80, 0.10, 0.10, 1.0), 0.15),
        FruitSpec("orange", ((0.033, 0.0),), (1.00, 0.55, 0.05, 1.0), 0.14),
        FruitSpec("pear", ((0.032, 0.0), (0.022, 0.035)), (0.75, 0.80, 0.25, 1.0), 0.14),
        FruitSpec("mangosteen", ((0.029, 0.0),), (0.30, 0.08, 0.22, 1.0), 0.09),
    )
}


def _static_compound(sim: SimClient, base_pos, parts: list[tuple[int, int, list[float], list[float]]]) -> int:
    """One static multibody whose links are ``(collision, visual, position, orientation_xyzw)`` parts."""
    n = len(parts)
    return sim.p.createMultiBody(
        baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=-1, basePosition=list(base_pos),
        linkMasses=[0] * n, linkCollisionShapeIndices=[c for c, _, _, _ in parts],
        linkVisualShapeIndices=[v for _, v, _, _ in parts], linkPositions=[p for _, _, p, _ in parts],
        linkOrientations=[o for _, _, _, o in parts], linkInertialFramePositions=[[0, 0, 0]] * n,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * n, linkParentIndices=[0] * n,
        linkJointTypes=[pybullet.JOINT_FIXED] * n, linkJointAxis=[[0, 0, 1]] * n,
    )


def _box(sim: SimClient, half, rgba) -> tuple[int, int]:
    return (sim.p.createCollisionShape(pybullet.GEOM_BOX, halfExtents=list(half)),
            sim.p.createVisualShape(pybullet.GEOM_BOX, halfExtents=list(half), rgbaColor=list(rgba)))


def add_floor(sim: SimClient) -> int:
    """An infinite static plane at z = 0 (name ``"floor"``), drawn as a 20 m square (PyBullet has no plane
    visual for procedural bodies)."""
    col = sim.p.createCollisionShape(pybullet.GEOM_PLANE)
    vis = sim.p.createVisualShape(pybullet.GEOM_BOX, halfExtents=[10.0, 10.0, 0.001],
                                  visualFramePosition=[0.0, 0.0, -0.001], rgbaColor=[0.62, 0.62, 0.60, 1.0])
    return sim.add_body("floor", sim.p.createMultiBody(0, col, vis))


def add_table(sim: SimClient, center_xy, size=TABLE_SIZE, name: str = "table") -> int:
    """A static table (top + 4 legs) centred at ``center_xy`` with its top surface at ``size[2]``."""
    sx, sy, h = size
    top = _box(sim, (sx / 2, sy / 2, 0.02), (0.90, 0.90, 0.85, 1.0))
    leg = _box(sim, (0.025, 0.025, (h - 0.04) / 2), (0.40, 0.30, 0.20, 1.0))
    parts = [(*top, [0, 0, h - 0.02], [0, 0, 0, 1])]
    for dx in (-1, 1):
        for dy in (-1, 1):
            parts.append((*leg, [dx * (sx / 2 - 0.04), dy * (sy / 2 - 0.04), (h - 0.04) / 2], [0, 0, 0, 1]))
    return sim.add_body(name, _static_compound(sim, (center_xy[0], center_xy[1], 0.0), parts))


def add_fruit(sim: SimClient, kind: str, surface_point, name: str = "fruit") -> int:
    """A dynamic fruit resting on ``surface_point`` ``(x, y, z_surface)``."""
    if kind not in FRUITS:
        raise ValueError(f"add_fruit: unknown fruit {kind!r}; choose from {sorted(FRUITS)}")
    spec = FRUITS[kind]
    radii = [r for r, _ in spec.spheres]
    offsets = [[0.0, 0.0, z] for _, z in spec.spheres]
    col = sim.p.createCollisionShapeArray([pybullet.GEOM_SPHERE] * len(radii), radii=radii,
                                          collisionFramePositions=offsets)
    vis = sim.p.createVisualShapeArray([pybullet.GEOM_SPHERE] * len(radii), radii=radii,
                                       visualFramePositions=offsets, rgbaColors=[list(spec.rgba)] * len(radii))
    x, y, z = surface_point
    body = sim.p.createMultiBody(spec.mass, col, vis, basePosition=[x, y, z + spec.radius])
    # Rolling / spinning friction and damping stop a sphere from rolling off the table forever.
    sim.p.changeDynamics(body, -1, lateralFriction=1.2, spinningFriction=0.005, rollingFriction=0.002,
                         linearDamping=0.1, angularDamping=0.3)
    return sim.add_body(name, body)


def add_bowl(sim: SimClient, position, name: str = "bowl", segments: int = 16) -> int:
    """A static shallow bowl (disc + ``segments`` wall boxes) standing at ``position`` ``(x, y, z_surface)``."""
    rgba = (0.2, 0.6, 0.9, 1.0)
    r = BOWL_INNER_RADIUS
    disc = (sim.p.createCollisionShape(pybullet.GEOM_CYLINDER, radius=r + 0.01, height=0.01),
            sim.p.createVisualShape(pybullet.GEOM_CYLINDER, radius=r + 0.01, length=0.01, rgbaColor=list(rgba)))
    parts = [(*disc, [0, 0, 0.005], [0, 0, 0, 1])]
    half_len = 2 * math.pi * (r + 0.01) / segments * 0.6
    for k in range(segments):
        th = 2 * math.pi * k / segments
        wall = _box(sim, (0.006, half_len, BOWL_WALL_HEIGHT / 2), rgba)
        parts.append((*wall, [(r + 0.006) * math.cos(th), (r + 0.006) * math.sin(th), BOWL_WALL_HEIGHT / 2],
                      list(quat_to_xyzw(quat_from_yaw(th)))))
    return sim.add_body(name, _static_compound(sim, position, parts))


class Cabinet:
    """The drawer cabinet: a fixed URDF body with ``drawer_joint`` and a ``handle_link`` frame.

    Args:
        sim: the client.
        position: ``(3,)`` world position of the cabinet origin (floor, centre of the footprint).
        yaw: rotation about z; at 0 the drawer front looks along world -x.
        opening: initial drawer opening (m).
        friction_force: Coulomb-like drawer friction (N), via the joint's velocity motor.
    """

    def __init__(self, sim: SimClient, position, yaw: float, opening: float, friction_force: float,
                 name: str = "cabinet"):
        path = ARX_LIFT.urdf_path().parent / CABINET_FILE
        if not path.is_file():
            raise FileNotFoundError(f"Cabinet: URDF not found at {path} (regenerate with "
                                    "`python -m dt_gym.envs.pybullet.urdf_builder`)")
        self.sim = sim
        self.id = sim.add_body(name, sim.p.loadURDF(
            str(path), basePosition=list(position), baseOrientation=list(quat_to_xyzw(quat_from_yaw(yaw))),
            useFixedBase=True, flags=pybullet.URDF_USE_INERTIA_FROM_FILE))
        names = {sim.p.getJointInfo(self.id, j)[1].decode(): j for j in range(sim.p.getNumJoints(self.id))}
        self.drawer_joint, self.handle_link = names["drawer_joint"], names["handle_joint"]
        sim.p.resetJointState(self.id, self.drawer_joint, float(opening))
        sim.p.changeDynamics(self.id, self.drawer_joint, lateralFriction=1.5)  # drawer link carries the handle
        self.friction_force = float(friction_force)
        self.apply_friction()

    def apply_friction(self) -> None:
        """(Re)apply the drawer friction: PyBullet's default joint velocity motor, used as Coulomb friction."""
        self.sim.p.setJointMotorControl2(self.id, self.drawer_joint, pybullet.VELOCITY_CONTROL, targetVelocity=0.0,
                                         force=self.friction_force)

    @property
    def opening(self) -> float:
        """Drawer opening (m), 0 = closed."""
        return float(self.sim.p.getJointState(self.id, self.drawer_joint)[0])

    def handle_pose(self) -> np.ndarray:
        """``(7,)`` world pose of the handle bar centre (its x axis points into the cabinet)."""
        return self.sim.link_pose(self.id, self.handle_link)

    def outward_normal(self) -> np.ndarray:
        """``(3,)`` horizontal unit vector pointing out of the drawer front (the opening direction)."""
        q = self.handle_pose()[3:]
        n = -quat_apply(q, np.array([1.0, 0.0, 0.0]))
        n[2] = 0.0
        return n / np.linalg.norm(n)
