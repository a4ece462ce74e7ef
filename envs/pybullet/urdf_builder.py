"""Generate the ARX LIFT analogue robot URDF and the drawer cabinet URDF from code (primitive geometry only).

The committed files ``dt_gym/assets/arx_lift/arx_lift.urdf`` and ``drawer_cabinet.urdf`` are the output of
:func:`write_assets`; a test checks they equal a fresh generation. Regenerate with::

    python -m dt_gym.envs.pybullet.urdf_builder

Kinematic facts (not files) taken from public ARX material:

* ARX5 / X5 arm joint offsets (arx5-sdk ``models/arx5.urdf``, MIT): j1 z at 0.0603; j2 y at (0.02, 0, 0.0402);
  j3 y at (-0.264, 0, 0) rolled by pi; j4 y at (0.245, 0, -0.056); j5 z at (0.06575, -0.001, -0.0825);
  j6 x at (0.02845, 0, 0.0825) rolled by pi; TCP 0.145 along link6 x. The zero pose is folded (upper arm back).
* X5 joint limits (arx5-sdk ``config.h``): lower (-3.14, -0.05, -0.1, -1.6, -1.57, -2), upper
  (2.618, 3.14, 3.24, 1.55, 1.57, 2); gripper stroke 0.088 m.
* LIFT: holonomic chassis driven by a body twist ``(vx, vy, wz)``; lift range 0-0.38 m (ARXroboticsX LIFT-mini).

The chassis footprint, mast height and camera placement are our assumptions (no public spec sheet).

Tree (the virtual planar base makes the robot a fixed-base multibody, so the base is position-controlled
through joints instead of teleported)::

    world -base_x(prismatic x)- -base_y(prismatic y)- -base_yaw(revolute z, +-100 rad)- base_link
    base_link -lift(prismatic z, 0..0.38)- lift_link -+- head_camera_link (fixed, pitched down)
                                                      +- arm_base -joint1..joint6- link6 -+- finger_left/right
                                                                                         +- wrist_camera_link
                                                                                         +- ee_link (TCP)

``base_yaw`` is ``revolute`` with wide limits, not ``continuous``: Pinocchio represents a continuous joint with
``(cos, sin)`` (nq = 2), which breaks the one-value-per-joint layout the state vector uses.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

__all__ = [
    "ARM_MOUNT",
    "LIFT_RANGE",
    "FINGER_STROKE",
    "HEAD_PITCH_DEG",
    "DRAWER_TRAVEL",
    "DRAWER_HEIGHT",
    "robot_urdf",
    "cabinet_urdf",
    "asset_dir",
    "write_assets",
    "ROBOT_FILE",
    "CABINET_FILE",
]

ROBOT_FILE = "arx_lift.urdf"
CABINET_FILE = "drawer_cabinet.urdf"

# ----------------------------------------------------------------------------------------- robot parameters (m)
CHASSIS = (0.50, 0.44, 0.18)  # chassis box (x, y, z); an assumption, no public LIFT spec sheet
CHASSIS_Z0 = 0.06  # ground clearance: the chassis never touches the floor (the base is driven kinematically)
COLUMN_X = -0.12  # x of the lift column in base_link
COLUMN_H = 0.50  # height of the fixed column
LIFT_RANGE = (0.0, 0.38)  # LIFT-mini SDK set_height range
# Arm base on the lift carriage in base_link at lift = 0. The lateral offset mimics a LIFT "right arm" and keeps
# the head camera's view of the target clear of the arm.
ARM_MOUNT = (0.06, -0.12, 0.45)
HEAD_PITCH_DEG = 55.0  # head camera pitch below the horizon
TCP_OFFSET = 0.135  # ee_link along link6 x: between the fingertips (ARX5 eef is 0.145 to the gripper tip)
FINGER_STROKE = 0.044  # per finger: 0.088 m total opening (X5 gripper width)

# (lower, upper, effort N*m, velocity rad/s) of joint1..joint6: X5 limits and torques
ARM_LIMITS = (
    (-3.14, 2.618, 30.0, 4.0),
    (-0.05, 3.14, 40.0, 4.0),
    (-0.1, 3.24, 30.0, 4.5),
    (-1.6, 1.55, 15.0, 4.5),
    (-1.57, 1.57, 10.0, 5.0),
    (-2.0, 2.0, 10.0, 5.0),
)

# --------------------------------------------------------------------------------------- cabinet parameters (m)
CABINET_SIZE = (0.45, 0.50, 0.80)  # depth (x), width (y), height (z); the front face is at x = -depth / 2
DRAWER_HEIGHT = 0.65  # height of the drawer centre (and of the handle bar) above the floor
DRAWER_OPENING_H = 0.14  # height of the drawer opening
DRAWER_TRAVEL = 0.35  # prismatic range of drawer_joint
HANDLE_LENGTH = 0.14  # handle bar length (along the cabinet y axis)
HANDLE_PROUD = 0.05  # handle bar distance in front of the drawer front panel
BOARD = 0.02  # board thickness

GREY, DARK, ALU = "0.75 0.75 0.77 1", "0.15 0.15 0.17 1", "0.85 0.86 0.88 1"
WOOD, FRONT = "0.55 0.40 0.25 1", "0.80 0.75 0.65 1"


# ------------------------------------------------------------------------------------------------ XML helpers
def _f(*xs: float) -> str:
    """Space-separated numbers with a fixed format, so generation is byte-for-byte reproducible."""
    return " ".join(f"{x:.6g}" if x != 0 else "0" for x in xs)


def _geometry(kind: str, dims: tuple[float, ...]) -> str:
    if kind == "box":
        return f'<box size="{_f(*dims)}"/>'
    if kind == "cylinder":
        return f'<cylinder radius="{_f(dims[0])}" length="{_f(dims[1])}"/>'
    raise ValueError(f"urdf_builder: unknown geometry kind {kind!r}")


def _shape(kind: str, dims, xyz=(0, 0, 0), rpy=(0, 0, 0), color=GREY, collide=True) -> str:
    origin = f'<origin xyz="{_f(*xyz)}" rpy="{_f(*rpy)}"/>'
    geom = _geometry(kind, dims)
    s = (f'    <visual>{origin}<geometry>{geom}</geometry>'
         f'<material name="c_{color.replace(" ", "_")}"><color rgba="{color}"/></material></visual>\n')
    if collide:
        s += f"    <collision>{origin}<geometry>{geom}</geometry></collision>\n"
    return s


def _inertial(mass: float, inertia: tuple[float, float, float] | None = None, xyz=(0, 0, 0)) -> str:
    # Moving links need a non-zero mass and inertia in PyBullet; pure frames (mass 0) get an explicit zero
    # inertial, because PyBullet gives a link without one a mass of 1 kg.
    if inertia is None:
        inertia = (max(mass * 1e-3, 1e-5),) * 3 if mass > 0 else (0.0, 0.0, 0.0)
    ixx, iyy, izz = inertia
    return (f'    <inertial><origin xyz="{_f(*xyz)}" rpy="0 0 0"/><mass value="{_f(mass)}"/>'
            f'<inertia ixx="{_f(ixx)}" ixy="0" ixz="0" iyy="{_f(iyy)}" iyz="0" izz="{_f(izz)}"/></inertial>\n')


def _link(name: str, body: str = "", inertial: str = "") -> str:
    return f'  <link name="{name}">\n{inertial or _inertial(0.0)}{body}  </link>\n'


def _joint(name: str, kind: str, parent: str, child: str, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=(0, 0, 1),
           limits: tuple[float, float, float, float] | None = None, damping: float = 0.0) -> str:
    s = (f'  <joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
         f'<origin xyz="{_f(*xyz)}" rpy="{_f(*rpy)}"/>')
    if kind != "fixed":
        lo, hi, effort, vel = limits
        s += (f'<axis xyz="{_f(*axis)}"/><limit lower="{_f(lo)}" upper="{_f(hi)}" effort="{_f(effort)}" '
              f'velocity="{_f(vel)}"/><dynamics damping="{_f(damping)}" friction="0"/>')
    return s + "</joint>\n"


def _box_inertia(m: float, sx: float, sy: float, sz: float) -> tuple[float, float, float]:
    return m * (sy**2 + sz**2) / 12, m * (sx**2 + sz**2) / 12, m * (sx**2 + sy**2) / 12


# ------------------------------------------------------------------------------------------------ robot
def robot_urdf() -> str:
    """URDF text of the ARX LIFT analogue (names match :data:`dt_gym.embodiment.ARX_LIFT`)."""
    pi = math.pi
    s = '<?xml version="1.0"?>\n<robot name="arx_lift_analogue">\n'
    # virtual planar base: small masses on the virtual links, the chassis carries the real mass
    s += _link("world")
    s += _link("base_x_link", inertial=_inertial(0.01))
    s += _link("base_y_link", inertial=_inertial(0.01))
    s += _joint("base_x", "prismatic", "world", "base_x_link", axis=(1, 0, 0), limits=(-50, 50, 2000, 1.0))
    s += _joint("base_y", "prismatic", "base_x_link", "base_y_link", axis=(0, 1, 0), limits=(-50, 50, 2000, 1.0))
    cx, cy, cz = CHASSIS
    body = _shape("box", CHASSIS, xyz=(0, 0, CHASSIS_Z0 + cz / 2), color=DARK)
    for wx in (0.17, -0.17):  # visual-only wheels: the base is driven through the virtual joints
        for wy in (0.20, -0.20):
            body += _shape("cylinder", (0.06, 0.05), xyz=(wx, wy, 0.06), rpy=(pi / 2, 0, 0),
                           color="0.05 0.05 0.05 1", collide=False)
    body += _shape("box", (0.10, 0.14, COLUMN_H), xyz=(COLUMN_X, 0, CHASSIS_Z0 + cz + COLUMN_H / 2), color=ALU)
    s += _link("base_link", body, _inertial(30.0, _box_inertia(30.0, cx, cy, cz), xyz=(0, 0, CHASSIS_Z0 + cz / 2)))
    s += _joint("base_yaw", "revolute", "base_y_link", "base_link", axis=(0, 0, 1), limits=(-100, 100, 2000, 2.0))

    # lift carriage: inner mast + arm shelf; the head camera and the arm ride on it
    mx, my, mz = ARM_MOUNT
    shelf = (mx - COLUMN_X) + 0.05
    carriage = _shape("box", (shelf, abs(my) + 0.16, 0.04), xyz=(shelf / 2, my / 2, -0.02))
    carriage += _shape("box", (0.08, 0.12, 0.76), xyz=(0, 0, 0.15))
    s += _link("lift_link", carriage, _inertial(3.0, (0.02, 0.02, 0.02)))
    s += _joint("lift", "prismatic", "base_link", "lift_link", xyz=(COLUMN_X, 0, mz), axis=(0, 0, 1),
                limits=(*LIFT_RANGE, 2000, 0.1))
    # head camera looks along its +x; a positive pitch about y tilts the view down
    s += _link("head_camera_link", _shape("box", (0.03, 0.09, 0.03), color=DARK, collide=False), _inertial(0.05))
    s += _joint("head_camera_joint", "fixed", "lift_link", "head_camera_link", xyz=(0.06, 0, 0.55),
                rpy=(0, math.radians(HEAD_PITCH_DEG), 0))

    # ARX5-like 6-DoF arm
    s += _link("arm_base", _shape("cylinder", (0.05, 0.06), xyz=(0, 0, 0.03)), _inertial(0.44))
    s += _joint("arm_mount", "fixed", "lift_link", "arm_base", xyz=(mx - COLUMN_X, my, 0))
    s += _link("link1", _shape("cylinder", (0.04, 0.05), xyz=(0, 0, 0.015)), _inertial(0.06))
    s += _joint("joint1", "revolute", "arm_base", "link1", xyz=(0, 0, 0.0603), axis=(0, 0, 1), limits=ARM_LIMITS[0])
    upper = _shape("box", (0.264, 0.05, 0.05), xyz=(-0.132, 0, 0), color=ALU)  # points back at q2 = 0
    upper += _shape("cylinder", (0.035, 0.07), rpy=(pi / 2, 0, 0), color=DARK, collide=False)
    s += _link("link2", upper, _inertial(1.07))
    s += _joint("joint2", "revolute", "link1", "link2", xyz=(0.02, 0, 0.0402), axis=(0, 1, 0), limits=ARM_LIMITS[1])
    fore = _shape("box", (0.245, 0.045, 0.045), xyz=(0.1225, 0, -0.028), color=ALU)
    fore += _shape("cylinder", (0.03, 0.065), rpy=(pi / 2, 0, 0), color=DARK, collide=False)
    s += _link("link3", fore, _inertial(0.50))
    s += _joint("joint3", "revolute", "link2", "link3", xyz=(-0.264, 0, 0), rpy=(pi, 0, 0), axis=(0, 1, 0),
                limits=ARM_LIMITS[2])
    s += _link("link4", _shape("box", (0.07, 0.04, 0.04), xyz=(0.035, 0, -0.04)), _inertial(0.08))
    s += _joint("joint4", "revolute", "link3", "link4", xyz=(0.245, 0, -0.056), axis=(0, 1, 0), limits=ARM_LIMITS[3])
    s += _link("link5", _shape("cylinder", (0.03, 0.08), xyz=(0, 0, 0.04)), _inertial(0.60))
    s += _joint("joint5", "revolute", "link4", "link5", xyz=(0.06575, -0.001, -0.0825), axis=(0, 0, 1),
                limits=ARM_LIMITS[4])
    s += _link("link6", _shape("box", (0.06, 0.09, 0.04), xyz=(0.045, 0, 0), color=DARK), _inertial(0.40))
    s += _joint("joint6", "revolute", "link5", "link6", xyz=(0.02845, 0, 0.0825), rpy=(pi, 0, 0), axis=(1, 0, 0),
                limits=ARM_LIMITS[5])
    # wrist camera on top of the palm, looking along +x and slightly down toward the fingers
    s += _link("wrist_camera_link", _shape("box", (0.02, 0.05, 0.02), color=DARK, collide=False), _inertial(0.02))
    s += _joint("wrist_camera_joint", "fixed", "link6", "wrist_camera_link", xyz=(0.03, 0, 0.06),
                rpy=(0, math.radians(25), 0))
    # parallel fingers slide along +-y of link6; the inner face of each finger sits at y = +-q
    for side, sgn in (("left", 1), ("right", -1)):
        finger = _shape("box", (0.075, 0.012, 0.03), xyz=(0.0375, sgn * 0.006, 0), color="0.3 0.3 0.3 1")
        s += _link(f"finger_{side}", finger, _inertial(0.05))
        s += _joint(f"finger_{side}_joint", "prismatic", "link6", f"finger_{side}", xyz=(0.075, 0, 0),
                    axis=(0, sgn, 0), limits=(0.0, FINGER_STROKE, 40.0, 0.1))
    s += _link("ee_link")
    s += _joint("ee_joint", "fixed", "link6", "ee_link", xyz=(TCP_OFFSET, 0, 0))
    return s + "</robot>\n"


# ------------------------------------------------------------------------------------------------ cabinet
def cabinet_urdf() -> str:
    """URDF text of a fixed cabinet with one drawer on ``drawer_joint`` (prismatic along the cabinet's -x).

    The cabinet origin is on the floor at the centre of its footprint and its front face looks along -x, so a
    robot standing at -x in front of a cabinet with yaw 0 faces it. ``handle_link`` marks the centre of the
    handle bar (a fixed frame on the drawer, used for privileged expert targets).
    """
    t, (D, W, H) = BOARD, CABINET_SIZE
    b = _shape("box", (D, W, t), xyz=(0, 0, t / 2), color=WOOD)  # bottom
    b += _shape("box", (D, W, t), xyz=(0, 0, H - t / 2), color=WOOD)  # top
    b += _shape("box", (D, t, H), xyz=(0, W / 2 - t / 2, H / 2), color=WOOD)  # side +y
    b += _shape("box", (D, t, H), xyz=(0, -W / 2 + t / 2, H / 2), color=WOOD)  # side -y
    b += _shape("box", (t, W, H), xyz=(D / 2 - t / 2, 0, H / 2), color=WOOD)  # back
    z_below = DRAWER_HEIGHT - DRAWER_OPENING_H / 2 - t / 2 - 0.005
    z_above = DRAWER_HEIGHT + DRAWER_OPENING_H / 2 + t / 2 + 0.005
    b += _shape("box", (D - t, W - 2 * t, t), xyz=(-t / 2, 0, z_below), color=WOOD)  # shelf under the drawer
    b += _shape("box", (D - t, W - 2 * t, t), xyz=(-t / 2, 0, z_above), color=WOOD)  # face plate above it
    s = '<?xml version="1.0"?>\n<robot name="drawer_cabinet">\n'
    s += _link("cabinet", b)
    # drawer: tray + front panel + handle bar on two standoffs; its frame is the centre of the front face
    dw, dd, dh = W - 2 * t - 0.01, D - 2 * t, DRAWER_OPENING_H - 0.01
    d = _shape("box", (dd, dw, t), xyz=(dd / 2, 0, -dh / 2 + t / 2), color=WOOD)
    d += _shape("box", (dd, t, dh), xyz=(dd / 2, dw / 2 - t / 2, 0), color=WOOD)
    d += _shape("box", (dd, t, dh), xyz=(dd / 2, -dw / 2 + t / 2, 0), color=WOOD)
    d += _shape("box", (t, dw, dh), xyz=(dd - t / 2, 0, 0), color=WOOD)
    d += _shape("box", (t, W - 0.004, DRAWER_OPENING_H + 0.01), xyz=(-t / 2, 0, 0), color=FRONT)
    for sy in (1, -1):
        standoff_xyz = (-t - HANDLE_PROUD / 2, sy * (HANDLE_LENGTH / 2 - 0.01), 0)
        d += _shape("box", (HANDLE_PROUD, 0.015, 0.015), xyz=standoff_xyz, color=DARK)
    d += _shape("box", (0.018, HANDLE_LENGTH, 0.018), xyz=(-t - HANDLE_PROUD, 0, 0), color=DARK)
    s += _link("drawer", d, _inertial(1.5, (0.02, 0.02, 0.02), xyz=(dd / 2, 0, 0)))
    s += _joint("drawer_joint", "prismatic", "cabinet", "drawer", xyz=(-D / 2 + t, 0, DRAWER_HEIGHT),
                axis=(-1, 0, 0), limits=(0.0, DRAWER_TRAVEL, 200.0, 1.0), damping=2.0)
    s += _link("handle_link")
    s += _joint("handle_joint", "fixed", "drawer", "handle_link", xyz=(-t - HANDLE_PROUD, 0, 0))
    return s + "</robot>\n"


# ------------------------------------------------------------------------------------------------ files
def asset_dir() -> Path:
    """``dt_gym/assets/arx_lift`` inside the installed package."""
    import dt_gym.assets

    return Path(dt_gym.assets.__file__).resolve().parent / "arx_lift"


def write_assets(out_dir: str | Path | None = None) -> list[Path]:
    """Write both URDFs into ``out_dir`` (default: the package's asset folder) and return their paths."""
    out = Path(out_dir) if out_dir is not None else asset_dir()
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, text in ((ROBOT_FILE, robot_urdf()), (CABINET_FILE, cabinet_urdf())):
        path = out / name
        path.write_text(text)
        paths.append(path)
    return paths


if __name__ == "__main__":
    for p in write_assets(sys.argv[1] if len(sys.argv) > 1 else None):
        print(f"wrote {p}")
