"""A primitive "set table" kitchen for ManiSkill 3: a counter with a drawer, a fridge with a hinged door, an apple
and a bowl, built from boxes, spheres and cylinders on the public ``mani_skill`` API.

It stands in for MS-HAB's ReplicaCAD ``set_table`` scenes (which need HuggingFace data this project cannot
reach) and keeps their naming: the articulations are ``kitchen_counter`` (active joint: the drawer) and
``fridge`` (active joint: ``top_door``), the objects ``013_apple`` and ``024_bowl``. It is a *synthetic* scene;
numbers measured on it are not MS-HAB results.

World frame (metres): z up, the floor at z = 0. Both pieces of furniture stand against the wall ``x > 0`` and face
``-x``, where the robot works; the counter is centred on ``y = counter_y`` and the fridge on ``y = fridge_y``.

* The drawer slides out along ``-x`` (joint value = opening in metres, ``[0, drawer_travel]``); its handle is a
  horizontal bar (along ``y``) on the drawer front.
* The fridge door turns about a vertical hinge on the fridge's ``-y`` front edge; joint value = opening angle,
  ``[0, door_max_angle]``, positive opens the free edge towards ``-x``. Its handle is a horizontal bar along the
  door's width near the free edge. The apple lies on the shelf of the compartment behind the door.

The robot's wheels and base never collide with the floor (Fetch's base is driven through virtual joints, as in
ManiSkill's ReplicaCAD builder); the furniture ignores the wheels but not the base.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import sapien
from mani_skill.agents.robots.fetch import FETCH_BASE_COLLISION_BIT, FETCH_WHEELS_COLLISION_BIT
from mani_skill.utils.building.ground import build_ground
from mani_skill.utils.scene_builder import SceneBuilder
from mani_skill.utils.structs import Actor, Articulation

__all__ = ["SetTableLayout", "SetTableScene"]

# Joint frames: a SAPIEN joint moves along / about the x axis of its frame.
_Q_X_TO_MINUS_X = [0.0, 0.0, 0.0, 1.0]  # 180 deg about z: joint axis = -x
_Q_X_TO_Z = [0.7071067811865476, 0.0, -0.7071067811865476, 0.0]  # -90 deg about y: joint axis = +z


@dataclass(frozen=True)
class SetTableLayout:
    """Dimensions and placement of the primitive kitchen (metres, radians, kg/m^3)."""

    counter_y: float = 0.0  # y of the counter's centre line; its front face is the plane x = 0
    counter_depth: float = 0.6  # x extent of the counter body
    counter_width: float = 1.0  # y extent of the counter body
    counter_height: float = 0.9  # height of the counter top
    drawer_z: float = 0.64  # height of the drawer's floor
    drawer_depth: float = 0.5  # x extent of the drawer box
    drawer_width: float = 0.5  # y extent of the drawer box
    drawer_wall: float = 0.12  # height of the drawer's walls
    drawer_travel: float = 0.4  # joint upper limit: how far the drawer slides out
    drawer_handle_length: float = 0.2  # y length of the drawer handle bar
    handle_standoff: float = 0.09  # distance from a front face to the centre of its handle bar
    handle_bar: float = 0.02  # cross-section (square side) of both handle bars
    fridge_y: float = -1.4  # y of the fridge's centre line; its front face is the plane x = 0
    fridge_depth: float = 0.65  # x extent of the fridge body
    fridge_width: float = 0.6  # y extent of the fridge body (and width of the door)
    fridge_height: float = 1.8  # height of the fridge
    shelf_z: float = 0.95  # height of the compartment floor (the apple's shelf); the door covers z above it
    door_max_angle: float = 0.5 * np.pi  # joint upper limit of the door
    door_handle_z: float = 1.05  # height of the door's handle bar (horizontal, along the door's width)
    door_handle_length: float = 0.2  # length of the door handle bar
    door_handle_inset: float = 0.15  # distance from the door's free edge to the centre of its handle bar
    wall: float = 0.02  # thickness of every panel
    joint_damping: float = 5.0  # damping of the drawer and door joints (N s/m, N m s/rad)
    joint_friction: float = 0.05  # static friction of the drawer and door joints
    apple_radius: float = 0.035  # the apple is a sphere
    apple_density: float = 600.0  # ~0.16 kg
    bowl_radius: float = 0.065  # outer radius of the bowl's wall ring
    bowl_height: float = 0.05  # height of the bowl's wall
    bowl_density: float = 500.0  # ~0.1 kg
    bowl_segments: int = 12  # number of box segments forming the bowl's wall

    def __post_init__(self):
        for k, v in asdict(self).items():
            if not np.isfinite(v) or (v <= 0 and k not in ("counter_y", "fridge_y")):
                raise ValueError(f"SetTableLayout.{k} must be a finite number > 0, got {v}")
        if self.drawer_z + self.drawer_wall >= self.counter_height - self.wall:
            raise ValueError("SetTableLayout: the drawer does not fit under the counter top")
        if self.drawer_travel >= self.drawer_depth:
            raise ValueError("SetTableLayout: drawer_travel must be smaller than drawer_depth")
        if abs(self.counter_y - self.fridge_y) < 0.5 * (self.counter_width + self.fridge_width) + 0.3:
            raise ValueError("SetTableLayout: counter and fridge overlap or leave no room between them")
        if not 0 < self.door_max_angle <= np.pi:
            raise ValueError("SetTableLayout.door_max_angle must be in (0, pi]")
        if self.bowl_height >= self.drawer_wall or 2 * self.bowl_radius >= self.drawer_width - 2 * self.wall:
            raise ValueError("SetTableLayout: the bowl does not fit in the drawer")

    # ------------------------------------------------------------------ derived points (world frame)
    @property
    def drawer_handle_closed(self) -> np.ndarray:
        """(3,) centre of the drawer handle bar with the drawer closed."""
        z = self.drawer_z + 0.5 * self.drawer_wall + 0.02
        return np.array([-self.handle_standoff, self.counter_y, z])

    @property
    def door_hinge(self) -> np.ndarray:
        """(2,) xy of the door's hinge axis."""
        return np.array([-0.5 * self.wall, self.fridge_y - 0.5 * self.fridge_width])

    @property
    def door_radius(self) -> float:
        """Distance from the hinge axis to the centre of the door handle bar."""
        return self.fridge_width - self.door_handle_inset

    def door_handle(self, angle: float) -> np.ndarray:
        """(3,) centre of the door handle bar at door ``angle`` (radians)."""
        hx, hy = self.door_hinge
        # In the door frame the handle is at (-(wall/2 + standoff), radius); the door frame yaws by +angle.
        local = np.array([-(0.5 * self.wall + self.handle_standoff), self.door_radius])
        c, s = np.cos(angle), np.sin(angle)
        return np.array([hx + c * local[0] - s * local[1], hy + s * local[0] + c * local[1], self.door_handle_z])

    @property
    def fridge_cavity(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` (3,) corners of the compartment behind the door (inside the walls)."""
        w = self.wall
        low = np.array([w, self.fridge_y - 0.5 * self.fridge_width + w, self.shelf_z + w])
        high = np.array([self.fridge_depth - w, self.fridge_y + 0.5 * self.fridge_width - w, self.fridge_height - w])
        return low, high

    def drawer_floor(self, opening: float) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` (3,) corners of the drawer's inside (top at the wall height) at ``opening`` metres."""
        w = self.wall
        x0 = -opening + w  # the drawer front plate is at x = -opening
        low = np.array([x0 + w, self.counter_y - 0.5 * self.drawer_width + w, self.drawer_z + w])
        high = np.array([x0 + self.drawer_depth - w, self.counter_y + 0.5 * self.drawer_width - w,
                         self.drawer_z + self.drawer_wall])
        return low, high


def _material(rgba) -> sapien.render.RenderMaterial:
    return sapien.render.RenderMaterial(base_color=list(rgba))


def _box(builder, center, half, rgba, material=None) -> None:
    builder.add_box_collision(sapien.Pose(list(center)), list(half), material=material)
    builder.add_box_visual(sapien.Pose(list(center)), list(half), material=_material(rgba))


_WOOD, _LIGHT_WOOD, _WHITE, _GREY, _DARK = (0.55, 0.42, 0.3, 1), (0.8, 0.68, 0.5, 1), (0.92, 0.92, 0.95, 1), (
    0.75, 0.77, 0.8, 1), (0.15, 0.15, 0.15, 1)


class SetTableScene(SceneBuilder):
    """Builds the primitive kitchen into a ManiSkill scene (single env; ``num_envs == 1``).

    After :meth:`build`, :attr:`counter`, :attr:`fridge` (articulations), :attr:`apple`, :attr:`bowl` (actors)
    and :attr:`ground` exist, and ``articulations`` / ``movable_objects`` follow ReplicaCAD's
    ``"env-0_<id>"`` naming. Poses and joint values are set per episode by the env
    (:meth:`set_articulation_state`, ``apple.set_pose`` ...), not here: :meth:`initialize` only puts everything
    back to the layout's rest state.

    Args:
        env: the ManiSkill env being built.
        layout: dimensions and placement.
    """

    builds_lighting = False

    def __init__(self, env, layout: SetTableLayout | None = None):
        super().__init__(env, robot_init_qpos_noise=0.0)
        self.layout = layout or SetTableLayout()
        self.build_configs = ["dt_gym_set_table"]
        self.init_configs = ["dt_gym_set_table"]

    # ------------------------------------------------------------------ building
    def build(self, build_config_idxs=None):
        if self.env.num_envs != 1:
            raise ValueError(f"SetTableScene supports num_envs=1 only, got {self.env.num_envs}")
        L = self.layout
        self.ground = build_ground(self.scene, floor_width=20)
        # Fetch drives through virtual root joints: neither its wheels nor its base may touch the floor.
        self.ground.set_collision_group_bit(group=2, bit_idx=FETCH_WHEELS_COLLISION_BIT, bit=1)
        self.ground.set_collision_group_bit(group=2, bit_idx=FETCH_BASE_COLLISION_BIT, bit=1)
        grip = sapien.physx.PhysxMaterial(static_friction=1.0, dynamic_friction=0.8, restitution=0.0)
        self.counter = self._build_counter(L, grip)
        self.fridge = self._build_fridge(L, grip)
        for art in (self.counter, self.fridge):
            for link in art.links:
                link.set_collision_group_bit(group=2, bit_idx=FETCH_WHEELS_COLLISION_BIT, bit=1)
        self.apple = self._build_apple(L, grip)
        self.bowl = self._build_bowl(L, grip)
        self.articulations = {"env-0_kitchen_counter-0": self.counter, "env-0_fridge-0": self.fridge}
        self.movable_objects = {"env-0_013_apple-0": self.apple, "env-0_024_bowl-0": self.bowl}
        self.scene_objects = {**self.articulations, **self.movable_objects, "ground": self.ground}

    def _build_counter(self, L: SetTableLayout, grip) -> Articulation:
        ab = self.scene.create_articulation_builder()
        body = ab.create_link_builder()
        body.set_name("counter_body")
        w, D, W, H = L.wall, L.counter_depth, L.counter_width, L.counter_height
        cy = L.counter_y
        top_of_drawer_bay = L.drawer_z + L.drawer_wall + 0.04
        _box(body, (0.5 * D, cy, H - 0.5 * w), (0.5 * D, 0.5 * W, 0.5 * w), _LIGHT_WOOD)  # counter top
        _box(body, (0.5 * D, cy, 0.5 * (L.drawer_z - 0.01)), (0.5 * D, 0.5 * W, 0.5 * (L.drawer_z - 0.01)), _WOOD)
        _box(body, (D - 0.5 * w, cy, H / 2), (0.5 * w, 0.5 * W, H / 2), _WOOD)  # back
        # the front frame around the drawer bay and the side cabinets
        side_w = 0.5 * (W - L.drawer_width - 0.02)
        for sgn in (-1, 1):
            _box(body, (0.5 * D, cy + sgn * (0.5 * W - 0.5 * side_w), 0.5 * (H - w)),
                 (0.5 * D, 0.5 * side_w, 0.5 * (H - w)), _WOOD)
        _box(body, (0.5 * D, cy, 0.5 * (top_of_drawer_bay + H - w)),
             (0.5 * D, 0.5 * L.drawer_width + 0.01, 0.5 * (H - w - top_of_drawer_bay)), _WOOD)
        drawer = ab.create_link_builder(body)
        drawer.set_name("drawer")
        d, dw, dh = L.drawer_depth, L.drawer_width, L.drawer_wall
        # In the drawer frame x grows into the counter; the front plate is at x = 0.
        _box(drawer, (0.5 * d, 0, 0.5 * w), (0.5 * d, 0.5 * dw, 0.5 * w), _LIGHT_WOOD, grip)  # floor
        _box(drawer, (d - 0.5 * w, 0, 0.5 * dh), (0.5 * w, 0.5 * dw, 0.5 * dh), _LIGHT_WOOD)  # back
        for sgn in (-1, 1):
            _box(drawer, (0.5 * d, sgn * (0.5 * dw - 0.5 * w), 0.5 * dh), (0.5 * d, 0.5 * w, 0.5 * dh), _LIGHT_WOOD)
        front_h = top_of_drawer_bay - L.drawer_z - 0.01
        _box(drawer, (0.5 * w, 0, 0.5 * front_h), (0.5 * w, 0.5 * dw + 0.005, 0.5 * front_h), _LIGHT_WOOD)
        hz = L.drawer_handle_closed[2] - L.drawer_z
        hb = 0.5 * L.handle_bar
        _box(drawer, (-L.handle_standoff + 0.5 * w, 0, hz), (hb, 0.5 * L.drawer_handle_length, hb), _DARK, grip)
        for sgn in (-1, 1):  # standoffs holding the bar
            _box(drawer, (-0.5 * L.handle_standoff + 0.5 * w, sgn * (0.5 * L.drawer_handle_length - hb), hz),
                 (0.5 * L.handle_standoff - hb, hb, hb), _DARK)
        drawer.set_joint_name("drawer_joint")
        drawer.set_joint_properties(
            type="prismatic", limits=[[0.0, L.drawer_travel]],
            pose_in_parent=sapien.Pose([-0.5 * w, cy, L.drawer_z], _Q_X_TO_MINUS_X),
            pose_in_child=sapien.Pose([0, 0, 0], _Q_X_TO_MINUS_X),
            friction=L.joint_friction, damping=L.joint_damping,
        )
        ab.initial_pose = sapien.Pose()
        return ab.build(name="kitchen_counter-0", fix_root_link=True)

    def _build_fridge(self, L: SetTableLayout, grip) -> Articulation:
        ab = self.scene.create_articulation_builder()
        body = ab.create_link_builder()
        body.set_name("fridge_body")
        w, D, W, H, fy = L.wall, L.fridge_depth, L.fridge_width, L.fridge_height, L.fridge_y
        _box(body, (0.5 * D, fy, 0.5 * L.shelf_z), (0.5 * D, 0.5 * W, 0.5 * L.shelf_z), _WHITE)  # lower part
        _box(body, (0.5 * D, fy, L.shelf_z + 0.5 * w), (0.5 * D - w, 0.5 * W - w, 0.5 * w), _GREY, grip)  # shelf
        _box(body, (0.5 * D, fy, H - 0.5 * w), (0.5 * D, 0.5 * W, 0.5 * w), _WHITE)  # top
        _box(body, (D - 0.5 * w, fy, H / 2), (0.5 * w, 0.5 * W, H / 2), _WHITE)  # back
        zc, zh = 0.5 * (L.shelf_z + H), 0.5 * (H - L.shelf_z)
        for sgn in (-1, 1):
            _box(body, (0.5 * D, fy + sgn * (0.5 * W - 0.5 * w), zc), (0.5 * D, 0.5 * w, zh), _WHITE)
        door = ab.create_link_builder(body)
        door.set_name("top_door")
        # Door frame: origin on the hinge axis at the shelf height, x = outward normal of the closed door
        # reversed (pointing into the fridge), y along the door towards the free edge; the link's joint frame
        # turns x to z so the door yaws about +z.
        dz = 0.5 * (H - L.shelf_z)
        _box(door, (0, 0.5 * W, dz), (0.5 * w, 0.5 * W, dz), _WHITE)
        hb = 0.5 * L.handle_bar
        hx = -(0.5 * w + L.handle_standoff)
        hz = L.door_handle_z - L.shelf_z
        # a horizontal bar along the door's width (grasped from above, like the drawer handle)
        _box(door, (hx, L.door_radius, hz), (hb, 0.5 * L.door_handle_length, hb), _DARK, grip)
        for sgn in (-1, 1):
            _box(door, (0.5 * (hx - 0.5 * w), L.door_radius + sgn * (0.5 * L.door_handle_length - hb), hz),
                 (0.5 * L.handle_standoff - hb, hb, hb), _DARK)
        door.set_joint_name("top_door_joint")
        hinge = L.door_hinge
        door.set_joint_properties(
            type="revolute", limits=[[0.0, L.door_max_angle]],
            pose_in_parent=sapien.Pose([hinge[0], hinge[1], L.shelf_z], _Q_X_TO_Z),
            pose_in_child=sapien.Pose([0, 0, 0], _Q_X_TO_Z),
            friction=L.joint_friction, damping=L.joint_damping,
        )
        ab.initial_pose = sapien.Pose()
        return ab.build(name="fridge-0", fix_root_link=True)

    def _build_apple(self, L: SetTableLayout, grip) -> Actor:
        b = self.scene.create_actor_builder()
        b.add_sphere_collision(radius=L.apple_radius, material=grip, density=L.apple_density)
        b.add_sphere_visual(radius=L.apple_radius, material=_material((0.8, 0.08, 0.06, 1)))
        b.initial_pose = sapien.Pose([0.3, L.fridge_y, L.shelf_z + L.wall + L.apple_radius])
        return b.build(name="013_apple-0")

    def _build_bowl(self, L: SetTableLayout, grip) -> Actor:
        """A hollow bowl: a disc plus a ring of ``bowl_segments`` thin wall boxes (origin at the disc's bottom)."""
        b = self.scene.create_actor_builder()
        r, h, w, n = L.bowl_radius, L.bowl_height, 0.008, L.bowl_segments
        colour = _material((0.95, 0.85, 0.25, 1))
        b.add_cylinder_collision(sapien.Pose([0, 0, 0.004], _Q_X_TO_Z), radius=r - 0.5 * w, half_length=0.004,
                                 material=grip, density=L.bowl_density)
        b.add_cylinder_visual(sapien.Pose([0, 0, 0.004], _Q_X_TO_Z), radius=r - 0.5 * w, half_length=0.004,
                              material=colour)
        seg = r * np.tan(np.pi / n) + 0.002  # half length of a wall segment so neighbours overlap slightly
        for i in range(n):
            a = 2 * np.pi * i / n
            q = [np.cos(a / 2), 0, 0, np.sin(a / 2)]
            p = [(r - 0.5 * w) * np.cos(a), (r - 0.5 * w) * np.sin(a), 0.5 * h]
            b.add_box_collision(sapien.Pose(p, q), [0.5 * w, seg, 0.5 * h], material=grip, density=L.bowl_density)
            b.add_box_visual(sapien.Pose(p, q), [0.5 * w, seg, 0.5 * h], material=colour)
        b.initial_pose = sapien.Pose([0.25, L.counter_y, L.drawer_z + L.wall])
        return b.build(name="024_bowl-0")

    # ------------------------------------------------------------------ state
    def initialize(self, env_idx=None, init_config_idxs=None):
        """Drawer and door closed, furniture at its build pose (exactly: a seeded episode must not inherit float
        noise from the previous one), everything at rest."""
        for art in (self.counter, self.fridge):
            art.set_root_pose(sapien.Pose())
            art.set_qpos(art.qpos * 0)
            art.set_qvel(art.qvel * 0)

    @staticmethod
    def set_articulation_state(art: Articulation, value: float) -> None:
        """Put the single active joint of ``art`` at ``value`` with zero velocity."""
        art.set_qpos(art.qpos * 0 + float(value))
        art.set_qvel(art.qvel * 0)
