"""The analytical forward-kinematics baseline ("Analytical FK (Open-Loop)" in the world-model architecture table),
and the intended motion of a chunk for the ``fk`` planner: the EE trajectory its commands would give on an ideal
robot, for every action layout an :class:`~dt_gym.embodiment.Embodiment` can describe.

It has the world models' ``encode`` / ``rollout`` / ``predict`` interface and no learned parameters. For a
candidate chunk it integrates the commands open loop, as if every controller tracked them perfectly:

* base: the body twists of the base channels (``Embodiment.body_twist``: holonomic ``(vx, vy, wz)``,
  unicycle ``(v, wz)``, nothing for a fixed base) are integrated with :func:`dt_gym.geometry.integrate_planar_twist`
  over the embodiment's ``control_dt`` and ``base_substeps``, starting at the identity of ``B_t``;
* joints: joint-delta channels (``Embodiment.joint_delta_action``, physical units) are accumulated from the
  *measured* joint state (``Embodiment.joint_state``) and absolute joint targets (``joint_target_action``) set
  their joint, clipped to the URDF limits after every step as the position controllers clip their targets;
  other joints stay at their measured value and ``Embodiment.fixed_joints`` at their constant; Pinocchio FK
  (:class:`dt_gym.kinematics.RobotKinematics`) gives the EE frame in the embodiment's ``base_frame``;
* EE deltas (``ee_delta_action``): the commanded EE pose itself is integrated from the measured one (the state's
  ``ee_state``), translation and rotation vector applied in the base or the EE frame (``ee_delta_frame``), as an
  EE-delta controller's target moves;
* the integrated base pose maps the EE poses into ``B_t``.

It therefore cannot see contacts, controller lag or slip, which is what the learned models add.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dt_gym import geometry as G
from dt_gym.config_checks import check_numbers
from dt_gym.embodiment import Embodiment, get_embodiment
from dt_gym.kinematics import RobotKinematics
from dt_gym.models.world_models.inputs import check_actions, check_obs

__all__ = ["AnalyticalFKConfig", "AnalyticalFKContext", "AnalyticalFKModel"]


@dataclass
class AnalyticalFKConfig:
    """Settings of the open-loop FK baseline."""

    embodiment: str = "arx_lift_analogue"  # dt_gym.embodiment name (layout, URDF, EE frame, control period)
    horizon: int = 16  # H: actions per chunk = waypoints per trajectory
    base_frame: str = ""  # URDF frame the state's EE pose is in ("": the embodiment's base_frame)
    base_integration: str = "euler"  # integrate_planar_twist method: "euler" (what the simulators do) or "exact"
    clip_to_limits: bool = True  # clip integrated joint targets to the URDF limits after every step

    def __post_init__(self):
        check_numbers(self)  # every number finite (a NaN passes comparisons), ints ints
        if not isinstance(self.horizon, int) or self.horizon <= 0:
            raise ValueError(f"AnalyticalFKConfig.horizon must be a positive int, got {self.horizon!r}")
        if self.base_integration not in ("euler", "exact"):
            raise ValueError(f"AnalyticalFKConfig.base_integration must be 'euler' or 'exact', got "
                             f"{self.base_integration!r}")
        if not isinstance(self.base_frame, str):
            raise ValueError(f"AnalyticalFKConfig.base_frame must be a URDF frame name, got {self.base_frame!r}")


@dataclass
class AnalyticalFKContext:
    """Per-observation input of the FK rollout.

    Attributes:
        joints: ``(B, J)`` float64 measured joint values in :attr:`AnalyticalFKModel.joints` order.
        ee_pose: ``(B, 7)`` measured EE pose in ``B_t`` (the state's ``ee_state`` entries), for reference.
    """

    joints: np.ndarray
    ee_pose: np.ndarray

    @property
    def batch_size(self) -> int:
        return int(self.joints.shape[0])


class AnalyticalFKModel:
    """Open-loop kinematic rollout of candidate chunks.

    Args:
        config: settings (default: H = 16 for ``embodiment``, else the ARX LIFT analogue).
        embodiment: any robot's :class:`~dt_gym.embodiment.Embodiment` (``AnalyticalFKModel(embodiment=E)``),
            or the layout object to use instead of the registered one of ``config.embodiment`` (same name
            required), e.g. ``ARX_LIFT.replace(urdf="/path/to/arx_lift.urdf")`` for another copy of the URDF.
    """

    def __init__(self, config: AnalyticalFKConfig | None = None, embodiment: Embodiment | None = None):
        if config is None:  # the embodiment given says which robot; its name is the config's
            config = AnalyticalFKConfig(embodiment=embodiment.name) if embodiment is not None else AnalyticalFKConfig()
        self.config = config
        emb = embodiment if embodiment is not None else get_embodiment(config.embodiment)
        if emb.name != config.embodiment:
            raise ValueError(f"embodiment {emb.name!r} does not match config.embodiment {config.embodiment!r}")
        self.embodiment = emb
        self.base_frame = config.base_frame or emb.base_frame
        measured = [j for j, _ in emb.joint_state]
        targets = [j for j, _ in emb.joint_target_action if j not in measured]
        fixed = [(j, v) for j, v in emb.fixed_joints if j not in measured and j not in targets]
        self.joints = tuple(measured + targets + [j for j, _ in fixed])
        self._state_index = [i for _, i in emb.joint_state]
        # an unmeasured position-controlled joint starts at its first target (it is where the controller sends it)
        self._unmeasured = targets
        self._fixed = np.array([v for _, v in fixed], dtype=np.float64)
        self._delta_cols = [self.joints.index(j) for j, _ in emb.joint_delta_action]
        self._delta_actions = [i for _, i in emb.joint_delta_action]
        self._target_cols = [self.joints.index(j) for j, _ in emb.joint_target_action]
        self._target_actions = [i for _, i in emb.joint_target_action]
        self.kin = RobotKinematics(emb.urdf_path(), self.joints, emb.ee_frame)
        self._base_inv = G.pose_inverse(self._base_pose_checked())

    def _base_pose_checked(self) -> np.ndarray:
        """Pose of ``base_frame`` in the URDF root; it must not depend on the modelled joints."""
        lo = np.where(np.isfinite(self.kin.lower), self.kin.lower, -np.pi)
        hi = np.where(np.isfinite(self.kin.upper), self.kin.upper, np.pi)
        poses = [self.kin.fk(v, self.base_frame) for v in (lo, hi, 0.5 * (lo + hi))]
        if any(np.abs(p[:3] - poses[0][:3]).max() > 1e-9 or G.quat_angle(p[3:], poses[0][3:]) > 1e-9
               for p in poses[1:]):
            raise ValueError(f"base_frame {self.base_frame!r} moves with the joints {self.joints}; it must "
                             f"be the robot base the state's EE pose is expressed in")
        return poses[0]

    # ------------------------------------------------------------------ interface shared with the world models
    def num_parameters(self) -> int:
        """No learned parameters."""
        return 0

    def encode(self, obs: dict) -> AnalyticalFKContext:
        """Read the measured joints from ``obs["state"]`` ``(B, S)`` (cameras are not needed and not read)."""
        state = check_obs(obs, None, self.embodiment.state_dim)["state"].double().cpu().numpy()
        B = len(state)
        unmeasured = np.full((B, len(self._unmeasured)), np.nan)  # set by the first target in rollout()
        joints = np.concatenate([state[:, self._state_index], unmeasured,
                                 np.broadcast_to(self._fixed, (B, len(self._fixed)))], 1)
        return AnalyticalFKContext(joints, state[:, list(self.embodiment.ee_state)])

    def rollout(self, context: AnalyticalFKContext, actions) -> torch.Tensor:
        """Open-loop trajectories of all candidates, vectorised over ``(B, N)``.

        Args:
            context: from :meth:`encode`, batch ``B``.
            actions: ``(B, N, H, A)`` candidate chunks in the env's normalized action space.

        Returns:
            ``(B, N, H, 7)`` float32 EE poses in ``B_t``; waypoint ``h`` is the pose after action ``h``.
        """
        a, _ = check_actions(actions, self.config.horizon, self.embodiment.action_dim, batch=context.batch_size,
                             allow_single=False)
        a = a.double().cpu().numpy()
        B, N, H, _ = a.shape
        emb = self.embodiment
        base = G.integrate_planar_twist(np.zeros((B, N, 3)), emb.body_twist(a), emb.control_dt, emb.base_substeps,
                                        method=self.config.base_integration)  # (B, N, H, 3) in B_t
        phys = emb.denormalize(a)
        if emb.ee_delta_action:
            ee_base = self._integrate_ee(context.ee_pose, phys[..., list(emb.ee_delta_action)])
        else:
            ee_base = self.ee_in_base(self._joint_targets(context.joints, phys))  # (B, N, H, 7)
        return torch.from_numpy(G.pose_compose(G.se2_to_pose(base), ee_base)).float()

    def _joint_targets(self, joints0: np.ndarray, phys: np.ndarray) -> np.ndarray:
        """``(B, J)`` measured joints and ``(B, N, H, A)`` physical actions -> ``(B, N, H, J)`` joint targets."""
        B, N, H, _ = phys.shape
        deltas, targets = phys[..., self._delta_actions], phys[..., self._target_actions]
        q = np.repeat(joints0[:, None, :], N, axis=1)  # (B, N, J)
        qs = np.empty((B, N, H, len(self.joints)))
        for h in range(H):  # sequential in time only: each step's clip depends on the previous target
            q = q.copy()
            q[..., self._delta_cols] += deltas[..., h, :]
            q[..., self._target_cols] = targets[..., h, :]
            if self.config.clip_to_limits:
                q = np.clip(q, self.kin.lower, self.kin.upper)
            qs[:, :, h] = q
        return qs

    def _integrate_ee(self, ee0: np.ndarray, deltas: np.ndarray) -> np.ndarray:
        """``(B, 7)`` measured EE poses in the base frame and ``(B, N, H, 6)`` physical EE deltas
        ``[dp (m), rotation vector (rad)]`` -> ``(B, N, H, 7)`` commanded EE poses in the base frame."""
        B, N, H, _ = deltas.shape
        pose = np.repeat(np.asarray(ee0, np.float64)[:, None], N, axis=1)  # (B, N, 7)
        out = np.empty((B, N, H, 7))
        in_ee = self.embodiment.ee_delta_frame == "ee"
        for h in range(H):
            dp, rv = deltas[:, :, h, :3], deltas[:, :, h, 3:]
            angle = np.linalg.norm(rv, axis=-1)
            axis = np.where(angle[..., None] > 1e-12, rv / np.maximum(angle, 1e-12)[..., None], [1.0, 0.0, 0.0])
            dq = G.quat_from_axis_angle(axis, angle)
            q = pose[..., 3:]
            if in_ee:  # both the step and the rotation are expressed in the current EE frame
                pose = np.concatenate([pose[..., :3] + G.quat_apply(q, dp), G.quat_mul(q, dq)], -1)
            else:
                pose = np.concatenate([pose[..., :3] + dp, G.quat_mul(dq, q)], -1)
            pose[..., 3:] = G.quat_normalize(pose[..., 3:])
            out[:, :, h] = pose
        return out

    def predict(self, obs: dict, actions) -> torch.Tensor:
        """:meth:`encode` + :meth:`rollout`; ``(B, N, H, A) -> (B, N, H, 7)`` or ``(B, H, A) -> (B, H, 7)``."""
        context = self.encode(obs)
        a, single = check_actions(actions, self.config.horizon, self.embodiment.action_dim,
                                  batch=context.batch_size)
        traj = self.rollout(context, a)
        return traj.squeeze(1) if single else traj

    # ------------------------------------------------------------------ kinematics
    def ee_in_base(self, joints: np.ndarray) -> np.ndarray:
        """``(..., J)`` joint values (in :attr:`joints` order) to ``(..., 7)`` EE poses in the base frame."""
        return G.pose_compose(self._base_inv, self.kin.fk_batch(joints))

    def ee_from_state(self, state) -> np.ndarray:
        """``(B, S)`` raw states to the ``(B, 7)`` EE pose FK gives for their measured joints (base frame)."""
        return self.ee_in_base(self.encode({"state": state}).joints)
