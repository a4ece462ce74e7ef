"""Embodiment specs: the action and state layouts every model, checkpoint and refiner agrees on.

An :class:`Embodiment` is plain data (no simulator import). It says what each channel of a normalized action
``a in [-1, 1]^A`` means physically (base twist, joint deltas, absolute joint targets, EE deltas, gripper), which
state entries hold which URDF joints and the EE pose, the camera views, the URDF and its EE frame, and the control
period. Every checkpoint and dataset stores the whole embodiment (:meth:`Embodiment.to_json`), so it is
self-describing: a model trained on a user's robot loads without registering anything, and loading one into a
model for another layout raises :class:`EmbodimentMismatchError` naming the differing fields.

Users describe their own robot with the same dataclass (``Embodiment(...)``, or :meth:`Embodiment.from_json`);
:meth:`Embodiment.check_urdf` validates it against the URDF (joints, EE frame) with one clear error per problem.
Two embodiments ship, defined the same way:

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
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dt_gym.config_checks import check_embodiment_fields

__all__ = ["Embodiment", "EmbodimentMismatchError", "ARX_LIFT", "FETCH", "EMBODIMENTS", "get_embodiment",
           "resolve_embodiment", "DEFAULT_IMAGE_KEYS", "BASE_MODELS"]


DEFAULT_IMAGE_KEYS = ("head_rgb", "wrist_rgb")  # the paper's two views (head + wrist), dt_gym's observation keys


class EmbodimentMismatchError(ValueError):
    """A checkpoint, dataset or env was made for another action/state layout."""


BASE_MODELS = {"holonomic": 3, "unicycle": 2, "fixed": 0}  # base model -> number of base-velocity channels
EE_DELTA_FRAMES = ("base", "ee")


@dataclass(frozen=True)
class Embodiment:
    """Action/state layout of one robot.

    Physical action = ``action_offset + action_scale * a`` for a normalized action ``a in [-1, 1]^A``. Each action
    channel is at most one of: a base-velocity channel (``base_action``), a joint delta (``joint_delta_action``),
    an absolute joint target (``joint_target_action``), an EE delta (``ee_delta_action``: 6 channels ``dx, dy, dz``
    in metres and ``droll, dpitch, dyaw`` in radians, in ``ee_delta_frame``), or something the kinematic models
    ignore (the gripper, listed in ``gripper_action`` for documentation).
    """

    name: str
    action_names: tuple[str, ...]  # one name per action channel
    action_scale: tuple[float, ...]  # physical units per normalized unit (negative if the channel acts reversed)
    action_offset: tuple[float, ...]  # physical value at a = 0
    base_model: str  # "holonomic": channels (vx, vy, wz); "unicycle": (v, wz), both in the body frame; "fixed"
    base_action: tuple[int, ...]  # action indices of the base-velocity channels, in the order above
    joint_delta_action: tuple[tuple[str, int], ...]  # (URDF joint, action index) of joint-delta channels
    state_names: tuple[str, ...]  # one name per proprio-state entry
    joint_state: tuple[tuple[str, int], ...]  # (URDF joint, state index) of measured joint positions
    ee_state: tuple[int, ...]  # state indices of the EE pose in the base frame [x, y, z, qw, qx, qy, qz]
    control_dt: float  # seconds per action
    base_substeps: int  # integration sub-steps of the base command per action (see geometry.integrate_planar_twist)
    urdf: str  # a URDF path, or "pkg:<package>/<relative path>" inside an installed package (urdf_path())
    ee_frame: str  # URDF frame of the tool centre point
    fixed_joints: tuple[tuple[str, float], ...] = field(default=())  # joints FK holds at a constant value
    image_keys: tuple[str, ...] = DEFAULT_IMAGE_KEYS  # observation keys of the camera views, in model order
    joint_target_action: tuple[tuple[str, int], ...] = ()  # (URDF joint, action index) of absolute joint targets
    ee_delta_action: tuple[int, ...] = ()  # action indices of [dx, dy, dz, droll, dpitch, dyaw] (empty: none)
    ee_delta_frame: str = "base"  # EE deltas in the robot base frame ("base") or the current EE frame ("ee")
    gripper_action: tuple[int, ...] = ()  # gripper channels (the kinematic models ignore them)
    base_frame: str = "base_link"  # URDF frame the state's EE pose is expressed in (the robot base)

    def __post_init__(self):
        if not self.name or not isinstance(self.name, str):
            raise ValueError(f"Embodiment.name must be a non-empty str, got {self.name!r}")
        where = f"Embodiment {self.name!r}"
        for f in dataclasses.fields(self):  # JSON gives lists: store tuples, so equality and hashing hold
            v = getattr(self, f.name)
            if str(f.type).startswith("tuple"):
                if isinstance(v, (str, bytes)) or not isinstance(v, (list, tuple)):
                    # a string is a sequence too: "abcdefgh" would silently become 8 action names
                    raise ValueError(f"{where}: {f.name} must be a list, got {type(v).__name__} {v!r}")
                object.__setattr__(self, f.name, tuple(tuple(x) if isinstance(x, list) else x for x in v))
        check_embodiment_fields(self, where)
        A, S = len(self.action_names), len(self.state_names)
        if len(self.action_scale) != A or len(self.action_offset) != A:
            raise ValueError(f"{where}: action_scale and action_offset need {A} entries (one per action name)")
        if any(not float(x) != 0 for x in self.action_scale):  # negative: the channel moves the other way
            raise ValueError(f"{where}: action_scale entries must be non-zero, got {self.action_scale}")
        if self.base_model not in BASE_MODELS:
            raise ValueError(f"{where}: base_model must be one of {sorted(BASE_MODELS)}, got {self.base_model!r}")
        if len(self.base_action) != BASE_MODELS[self.base_model]:
            raise ValueError(f"{where}: a {self.base_model!r} base needs {BASE_MODELS[self.base_model]} base "
                             f"channels in base_action, got {len(self.base_action)}")
        if self.ee_delta_action and len(self.ee_delta_action) != 6:
            raise ValueError(f"{where}: ee_delta_action needs 6 channels [dx, dy, dz, droll, dpitch, dyaw], got "
                             f"{len(self.ee_delta_action)}")
        if self.ee_delta_frame not in EE_DELTA_FRAMES:
            raise ValueError(f"{where}: ee_delta_frame must be one of {EE_DELTA_FRAMES}, got {self.ee_delta_frame!r}")
        idx = [*self.base_action, *(i for _, i in self.joint_delta_action), *(i for _, i in self.joint_target_action),
               *self.ee_delta_action, *self.gripper_action]
        bad = sorted({i for i in idx if not (isinstance(i, int) and 0 <= i < A)})
        if bad:
            raise ValueError(f"{where}: action indices {bad} are out of range for {A} action channels")
        if len(set(idx)) != len(idx):
            dup = sorted({i for i in idx if idx.count(i) > 1})
            raise ValueError(f"{where}: action channels {dup} are given two roles (base, joint delta, joint target, "
                             f"EE delta, gripper are exclusive)")
        commanded = [j for j, _ in (*self.joint_delta_action, *self.joint_target_action)]
        if len(set(commanded)) != len(commanded):
            raise ValueError(f"{where}: a joint is commanded by two action channels: {commanded}")
        state_idx = [i for _, i in self.joint_state] + list(self.ee_state)
        bad = sorted({i for i in state_idx if not (isinstance(i, int) and 0 <= i < S)})
        if bad:
            raise ValueError(f"{where}: state indices {bad} are out of range for {S} state entries")
        if len(self.ee_state) != 7:
            raise ValueError(f"{where}: ee_state needs the 7 state indices of [x, y, z, qw, qx, qy, qz], got "
                             f"{len(self.ee_state)}")
        measured = {j for j, _ in self.joint_state}
        unmeasured = [j for j, _ in self.joint_delta_action if j not in measured]
        if unmeasured:
            raise ValueError(f"{where}: joint-delta channels {unmeasured} need the joint's measured position in "
                             f"joint_state (a delta is added to it)")
        if not self.control_dt > 0 or self.base_substeps < 1:
            raise ValueError(f"{where}: control_dt must be > 0 and base_substeps >= 1")
        if not self.image_keys or len(set(self.image_keys)) != len(self.image_keys) or "state" in self.image_keys:
            raise ValueError(f"{where}: image_keys must name 1 or more distinct camera views (not 'state'), got "
                             f"{self.image_keys}")

    # ------------------------------------------------------------------ JSON (checkpoints and datasets carry it)
    def to_json(self) -> dict:
        """Every field as JSON (tuples as lists): what checkpoints and dataset files store."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_json(cls, d: dict) -> Embodiment:
        """Inverse of :meth:`to_json`; unknown or missing fields raise ``ValueError`` naming them."""
        if not isinstance(d, dict):
            raise ValueError(f"an embodiment must be a JSON object, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        required = {f.name for f in dataclasses.fields(cls) if f.default is dataclasses.MISSING
                    and f.default_factory is dataclasses.MISSING}
        unknown, missing = sorted(set(d) - names), sorted(required - set(d))
        if unknown or missing:
            raise ValueError(f"embodiment JSON {d.get('name')!r}: " + "; ".join(
                p for p in (f"unknown fields {unknown}" if unknown else "",
                            f"missing fields {missing}" if missing else "") if p))
        return cls(**d)

    @staticmethod
    def is_full_json(d: dict) -> bool:
        """Whether ``d`` is a whole embodiment (:meth:`to_json`) rather than the first release's short layout."""
        return isinstance(d, dict) and "base_model" in d and "urdf" in d

    def check_urdf(self) -> None:
        """Load the URDF and check that every named joint and the EE / base frames exist in it; one
        ``ValueError`` naming the problem (a missing file, a URDF Pinocchio cannot parse, an unknown joint or
        frame, with the names the URDF does have)."""
        import pinocchio as pin

        where = f"Embodiment {self.name!r}"
        path = self.urdf_path()
        if not path.is_file():
            raise FileNotFoundError(f"{where}: URDF not found at {path}")
        try:
            model = pin.buildModelFromUrdf(str(path))
        except (RuntimeError, ValueError, OSError) as e:
            raise ValueError(f"{where}: the URDF {path} does not load in Pinocchio ({e})") from None
        known = [model.names[i] for i in range(1, model.njoints)]
        joints = {j for j, _ in (*self.joint_state, *self.fixed_joints, *self.joint_delta_action,
                                 *self.joint_target_action)}
        unknown = sorted(j for j in joints if not model.existJointName(j))
        if unknown:
            raise ValueError(f"{where}: joints {unknown} are not in {path.name} (its joints: {known})")
        for role in ("ee_frame", "base_frame"):
            frame = getattr(self, role)
            if not model.existFrame(frame):
                links = sorted({f.name for f in model.frames if f.type == pin.FrameType.BODY})
                raise ValueError(f"{where}: {role} {frame!r} is not a frame of {path.name} (its links: {links})")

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
        """``(..., A)`` normalized actions to ``(..., 3)`` body twists ``(vx, vy, wz)`` (vy = 0 for unicycle, all 0
        for a fixed base)."""
        a = np.asarray(a, dtype=np.float64)
        if self.base_model == "fixed":
            return np.zeros((*a.shape[:-1], 3))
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

    def check_same(self, other: Embodiment | dict, what: str = "checkpoint") -> None:
        """Raise :class:`EmbodimentMismatchError` naming every field in which ``other`` (an embodiment, or what a
        checkpoint stored: a whole one or the first release's short layout) differs from this one.

        Layouts alone are not enough: a model for a robot with the same action and state names but another URDF,
        EE frame or base model predicts motions this robot does not make."""
        if isinstance(other, dict) and not Embodiment.is_full_json(other):
            self.check_layout(other, what)  # the first release stored only the layout
            return
        if isinstance(other, dict):
            try:
                other = Embodiment.from_json(other)
            except (TypeError, ValueError) as e:
                raise EmbodimentMismatchError(f"{what}: its stored embodiment is invalid ({e})") from None
        diffs = [f.name for f in dataclasses.fields(self) if getattr(self, f.name) != getattr(other, f.name)]
        if diffs:
            def short(v):
                text = repr(list(v) if isinstance(v, tuple) else v)
                return text if len(text) <= 60 else text[:57] + "..."

            details = "; ".join(f"{k}: {what} has {short(getattr(other, k))}, expected {short(getattr(self, k))}"
                                for k in diffs[:4])
            listed = f"differing fields {diffs}: " if len(diffs) > 4 else ""
            raise EmbodimentMismatchError(f"{what} was made for embodiment {other.name!r}, not {self.name!r} "
                                          f"({listed}{details})")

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
    gripper_action=(10,),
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
    gripper_action=(7,),
)

EMBODIMENTS = {e.name: e for e in (ARX_LIFT, FETCH)}


def resolve_embodiment(stored: dict, name: str | None = None) -> Embodiment:
    """The embodiment a checkpoint or dataset stored: a whole one (:meth:`Embodiment.to_json`) is rebuilt as is;
    the first release's short layout (name, names, scales, control period) names a shipped one, looked up and
    checked against it."""
    if Embodiment.is_full_json(stored):
        return Embodiment.from_json(stored)
    emb = get_embodiment(stored.get("name") or name)
    emb.check_layout(stored)
    return emb


def get_embodiment(name: str) -> Embodiment:
    """A shipped embodiment by name (a user's robot is an :class:`Embodiment` passed to the models instead)."""
    try:
        return EMBODIMENTS[name]
    except KeyError:
        raise KeyError(f"unknown embodiment {name!r}; shipped: {sorted(EMBODIMENTS)} (for another robot, pass the "
                       f"Embodiment object itself)") from None
