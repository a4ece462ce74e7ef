"""Embodiment specs: the action and state layouts every model, checkpoint and refiner agrees on.

An :class:`Embodiment` is plain data (no simulator import). It says what each channel of a normalized action
``a in [-1, 1]^A`` means physically, where the base-velocity and joint-delta channels are (for the open-loop
FK baseline), which state entries hold which URDF joints, and the control period. World-model and policy
checkpoints store the embodiment name and layout; loading one into a model for another layout raises
:class:`EmbodimentMismatchError` naming the differing fields.

Two embodiments ship:

* :data:`ARX_LIFT` - the PyBullet ARX LIFT analogue (holonomic base, lift, 6-DoF arm, parallel gripper),
  11-D action ``[vx, vy, wz, d_lift, dq1..dq6, grip]`` at 10 Hz over 240 Hz physics.
* :data:`FETCH` - ManiSkill 3's Fetch with MS-HAB's 13-D normalized ``pd_joint_delta_pos`` action
  (7 arm deltas, gripper, head pan/tilt and torso deltas, forward velocity, yaw rate) at 20 Hz, and MS-HAB's
  42-D state.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import importlib.util
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Embodiment", "EmbodimentMismatchError", "ARX_LIFT", "FETCH", "EMBODIMENTS", "get_embodiment",
           "DEFAULT_IMAGE_KEYS"]


DEFAULT_IMAGE_KEYS = ("head_rgb", "wrist_rgb")  # the paper's two views (head + wrist), dt_gym's observation keys


class EmbodimentMismatchError(ValueError):
    """A checkpoint, dataset or env was made for another action/state layout."""


@dataclass(frozen=True)
class Embodiment:
    """Action/state layout of one robot.

    Physical action = ``action_offset + action_scale * a`` for a normalized action ``a in [-1, 1]^A``.
    """

    name: str
    action_names: tuple[str, ...]  # one name per action channel
    action_scale: tuple[float, ...]  # physical units per normalized unit
    action_offset: tuple[float, ...]  # physical value at a = 0
    base_model: str  # "holonomic": channels (vx, vy, wz); "unicycle": (v, wz), both in the body frame
    base_action: tuple[int, ...]  # action indices of the base-velocity channels, in the order above
    joint_delta_action: tuple[tuple[str, int], ...]  # (URDF joint, action index) of joint-delta channels
    state_names: tuple[str, ...]  # one name per proprio-state entry
    joint_state: tuple[tuple[str, int], ...]  # (URDF joint, state index) of measured joint positions
    ee_state: tuple[int, ...]  # state indices of the EE pose in the base frame [x, y, z, qw, qx, qy, qz]
    control_dt: float  # seconds per action
    base_substeps: int  # integration sub-steps of the base command per action (see geometry.integrate_planar_twist)
    urdf: str  # "pkg:<package>/<relative path>" resolved by urdf_path()
    ee_frame: str  # URDF frame of the tool centre point
    fixed_joints: tuple[tuple[str, float], ...] = field(default=())  # joints FK holds at a constant value
    image_keys: tuple[str, ...] = DEFAULT_IMAGE_KEYS  # observation keys of the camera views, in model order

    def __post_init__(self):
        A = len(self.action_names)
        if len(self.action_scale) != A or len(self.action_offset) != A:
            raise ValueError(f"{self.name}: action_scale/offset need {A} entries")
        if self.base_model not in ("holonomic", "unicycle"):
            raise ValueError(f"{self.name}: base_model must be 'holonomic' or 'unicycle', got {self.base_model!r}")
        want = 3 if self.base_model == "holonomic" else 2
        if len(self.base_action) != want:
            raise ValueError(f"{self.name}: a {self.base_model} base needs {want} base channels")
        idx = list(self.base_action) + [i for _, i in self.joint_delta_action]
        if any(not 0 <= i < A for i in idx) or len(set(idx)) != len(idx):
            raise ValueError(f"{self.name}: base/joint action indices must be distinct and in [0, {A})")
        S = len(self.state_names)
        if any(not 0 <= i < S for _, i in self.joint_state) or any(not 0 <= i < S for i in self.ee_state):
            raise ValueError(f"{self.name}: state indices must be in [0, {S})")
        if len(self.ee_state) != 7:
            raise ValueError(f"{self.name}: ee_state needs 7 indices")
        if self.control_dt <= 0 or self.base_substeps < 1:
            raise ValueError(f"{self.name}: control_dt must be > 0 and base_substeps >= 1")

    @property
    def action_dim(self) -> int:
        return len(self.action_names)

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    def denormalize(self, a) -> np.ndarray:
        """``(..., A)`` normalized actions to physical units."""
        return np.asarray(self.action_offset) + np.asarray(self.action_scale) * np.asarray(a, dtype=np.float64)

    def normalize(self, physical) -> np.ndarray:
        return (np.asarray(physical, dtype=np.float64) - np.asarray(self.action_offset)) / np.asarray(
            self.action_scale
        )

    def body_twist(self, a) -> np.ndarray:
        """``(..., A)`` normalized actions to ``(..., 3)`` body twists ``(vx, vy, wz)`` (vy = 0 for unicycle)."""
        phys = self.denormalize(a)[..., list(self.base_action)]
        if self.base_model == "unicycle":
            phys = np.stack([phys[..., 0], np.zeros_like(phys[..., 0]), phys[..., 1]], axis=-1)
        return phys

    def urdf_path(self) -> Path:
        """Absolute path of the URDF, resolved inside an installed package; clear error if it is missing."""
        if not self.urdf.startswith("pkg:"):
            return Path(self.urdf)
        package, _, rel = self.urdf[4:].partition("/")
        if importlib.util.find_spec(package) is None:
            raise FileNotFoundError(
                f"{self.name}: URDF {rel!r} lives in package {package!r}, which is not installed"
                + (" (pip install 'dt-gym[maniskill]')" if package == "mani_skill" else "")
            )
        path = Path(str(importlib.resources.files(package) / rel))
        if not path.is_file():
            raise FileNotFoundError(f"{self.name}: URDF not found at {path}")
        return path

    def layout(self) -> dict:
        """JSON-serialisable description stored in checkpoints and dataset sidecars."""
        return {
            "name": self.name,
            "action_names": list(self.action_names),
            "state_names": list(self.state_names),
            "action_scale": list(self.action_scale),
            "action_offset": list(self.action_offset),
            "control_dt": self.control_dt,
        }

    def check_layout(self, layout: dict, what: str = "checkpoint") -> None:
        """Raise :class:`EmbodimentMismatchError` if ``layout`` (from :meth:`layout`) differs from this one."""
        mine = self.layout()
        diffs = [k for k in mine if layout.get(k) != mine[k]]
        if diffs:
            details = "; ".join(f"{k}: {what} has {layout.get(k)!r}, expected {mine[k]!r}" for k in diffs)
            raise EmbodimentMismatchError(f"{what} was made for embodiment {layout.get('name')!r}, not "
                                          f"{self.name!r} ({details})")

    def replace(self, **changes) -> Embodiment:
        return dataclasses.replace(self, **changes)


# ---------------------------------------------------------------------------------------------- ARX LIFT analogue
ARX_ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 7))
# Limits from the ARX LIFT joystick scaling (0.2 m/s, 0.45 rad/s) and per-step lift / arm deltas at 10 Hz.
ARX_LIFT = Embodiment(
    name="arx_lift_analogue",
    action_names=("vx", "vy", "wz", "d_lift") + tuple(f"dq{i}" for i in range(1, 7)) + ("grip",),
    action_scale=(0.2, 0.2, 0.45, 0.01) + (0.12,) * 6 + (0.044,),
    # grip: -1 closed (0 m), +1 open (0.088 m total finger opening)
    action_offset=(0.0,) * 10 + (0.044,),
    base_model="holonomic",
    base_action=(0, 1, 2),
    joint_delta_action=(("lift", 3),) + tuple((j, 4 + i) for i, j in enumerate(ARX_ARM_JOINTS)),
    state_names=(
        ("lift",) + ARX_ARM_JOINTS + ("gripper_width", "lift_vel")
        + tuple(f"{j}_vel" for j in ARX_ARM_JOINTS)
        + ("base_vx", "base_vy", "base_wz", "ee_x", "ee_y", "ee_z", "ee_qw", "ee_qx", "ee_qy", "ee_qz")
    ),
    joint_state=(("lift", 0),) + tuple((j, 1 + i) for i, j in enumerate(ARX_ARM_JOINTS)),
    ee_state=tuple(range(18, 25)),
    control_dt=0.1,
    base_substeps=24,
    urdf="pkg:dt_gym.assets/arx_lift/arx_lift.urdf",
    ee_frame="ee_link",
    fixed_joints=(("finger_left_joint", 0.022), ("finger_right_joint", 0.022)),
)

# ---------------------------------------------------------------------------------------------- Fetch (MS-HAB)
FETCH_ARM_JOINTS = (
    "shoulder_pan_joint", "shoulder_lift_joint", "upperarm_roll_joint", "elbow_flex_joint",
    "forearm_roll_joint", "wrist_flex_joint", "wrist_roll_joint",
)
# MS-HAB's agent/qpos drops the three virtual base joints; this is ManiSkill's active-joint order without them.
FETCH_QPOS_JOINTS = (
    "torso_lift_joint", "head_pan_joint", "shoulder_pan_joint", "head_tilt_joint", "shoulder_lift_joint",
    "upperarm_roll_joint", "elbow_flex_joint", "forearm_roll_joint", "wrist_flex_joint", "wrist_roll_joint",
    "r_gripper_finger_joint", "l_gripper_finger_joint",
)
FETCH = Embodiment(
    name="fetch_mshab",
    action_names=tuple(f"d_{j.removesuffix('_joint')}" for j in FETCH_ARM_JOINTS)
    + ("gripper", "d_head_pan", "d_head_tilt", "d_torso_lift", "base_v", "base_wz"),
    # pd_joint_delta_pos: +-0.1 rad (m) per step; gripper absolute in [-0.01, 0.05] m; base +-1 m/s, +-3.14 rad/s
    action_scale=(0.1,) * 7 + (0.03,) + (0.1,) * 3 + (1.0, 3.14),
    action_offset=(0.0,) * 7 + (0.02,) + (0.0,) * 5,
    base_model="unicycle",
    base_action=(11, 12),
    joint_delta_action=tuple((j, i) for i, j in enumerate(FETCH_ARM_JOINTS))
    + (("head_pan_joint", 8), ("head_tilt_joint", 9), ("torso_lift_joint", 10)),
    state_names=tuple(f"qpos_{j}" for j in FETCH_QPOS_JOINTS) + tuple(f"qvel_{j}" for j in FETCH_QPOS_JOINTS)
    + ("tcp_x", "tcp_y", "tcp_z", "tcp_qw", "tcp_qx", "tcp_qy", "tcp_qz")
    + ("obj_x", "obj_y", "obj_z", "obj_qw", "obj_qx", "obj_qy", "obj_qz", "goal_x", "goal_y", "goal_z")
    + ("is_grasped",),
    joint_state=tuple((j, i) for i, j in enumerate(FETCH_QPOS_JOINTS)),
    ee_state=tuple(range(24, 31)),
    control_dt=0.05,
    # ManiSkill's PDBaseForwardVelController rotates the command with the yaw read once per control step.
    base_substeps=1,
    urdf="pkg:mani_skill/assets/robots/fetch/fetch.urdf",
    ee_frame="gripper_link",
)

EMBODIMENTS = {e.name: e for e in (ARX_LIFT, FETCH)}


def get_embodiment(name: str) -> Embodiment:
    try:
        return EMBODIMENTS[name]
    except KeyError:
        raise KeyError(f"unknown embodiment {name!r}; known: {sorted(EMBODIMENTS)}") from None
