"""The analytical forward-kinematics baseline ("Analytical FK (Open-Loop)" in the world-model architecture table).

It has the world models' ``encode`` / ``rollout`` / ``predict`` interface and no learned parameters. For a
candidate chunk it integrates the commands open loop, as if every controller tracked them perfectly:

* base: the body twists of the base channels (``Embodiment.body_twist``: holonomic ``(vx, vy, wz)`` or
  unicycle ``(v, wz)``) are integrated with :func:`dt_gym.geometry.integrate_planar_twist` over the
  embodiment's ``control_dt`` and ``base_substeps``, starting at the identity of ``B_t``;
* joints: the joint-delta channels (``Embodiment.joint_delta_action``, physical units) are accumulated from the
  *measured* joint state (``Embodiment.joint_state``), clipped to the URDF limits after every step as the
  position controllers clip their targets; joints without a delta channel stay at their measured value and
  ``Embodiment.fixed_joints`` at their constant;
* Pinocchio FK (:class:`dt_gym.kinematics.RobotKinematics`) gives the EE frame in ``base_frame`` and the
  integrated base pose maps it into ``B_t``.

It therefore cannot see contacts, controller lag or slip, which is what the learned models add.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dt_gym import geometry as G
from dt_gym.embodiment import Embodiment, get_embodiment
from dt_gym.kinematics import RobotKinematics
from dt_gym.models.wm_inputs import check_actions, check_obs

__all__ = ["AnalyticalFKConfig", "AnalyticalFKContext", "AnalyticalFKModel"]


@dataclass
class AnalyticalFKConfig:
    """Settings of the open-loop FK baseline."""

    embodiment: str = "arx_lift_analogue"  # dt_gym.embodiment name (layout, URDF, EE frame, control period)
    horizon: int = 16  # H: actions per chunk = waypoints per trajectory
    base_frame: str = "base_link"  # URDF frame the state's EE pose is expressed in (the robot base)
    base_integration: str = "euler"  # integrate_planar_twist method: "euler" (what the simulators do) or "exact"
    clip_to_limits: bool = True  # clip integrated joint targets to the URDF limits after every step

    def __post_init__(self):
        if not isinstance(self.horizon, int) or self.horizon <= 0:
            raise ValueError(f"AnalyticalFKConfig.horizon must be a positive int, got {self.horizon!r}")
        if self.base_integration not in ("euler", "exact"):
            raise ValueError(f"AnalyticalFKConfig.base_integration must be 'euler' or 'exact', got "
                             f"{self.base_integration!r}")
        if not self.base_frame:
            raise ValueError("AnalyticalFKConfig.base_frame must name a URDF frame")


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
        config: settings (default: ARX LIFT analogue, H = 16).
        embodiment: the layout object if not the registered one of ``config.embodiment`` (same name required);
            e.g. ``ARX_LIFT.replace(urdf="/path/to/arx_lift.urdf")`` to use another copy of the URDF.
    """

    def __init__(self, config: AnalyticalFKConfig | None = None, embodiment: Embodiment | None = None):
        self.config = config = config or AnalyticalFKConfig()
        emb = embodiment if embodiment is not None else get_embodiment(config.embodiment)
        if emb.name != config.embodiment:
            raise ValueError(f"embodiment {emb.name!r} does not match config.embodiment {config.embodiment!r}")
        self.embodiment = emb
        measured = [j for j, _ in emb.joint_state]
        self.joints = tuple(measured + [j for j, _ in emb.fixed_joints if j not in measured])
        self._state_index = [i for _, i in emb.joint_state]
        self._fixed = np.array([v for j, v in emb.fixed_joints if j not in measured], dtype=np.float64)
        unknown = [j for j, _ in emb.joint_delta_action if j not in measured]
        if unknown:
            raise ValueError(f"{emb.name}: joint-delta channels {unknown} have no measured joint in joint_state")
        self._delta_cols = [self.joints.index(j) for j, _ in emb.joint_delta_action]
        self._delta_actions = [i for _, i in emb.joint_delta_action]
        self.kin = RobotKinematics(emb.urdf_path(), self.joints, emb.ee_frame)
        self._base_inv = G.pose_inverse(self._base_pose_checked())

    def _base_pose_checked(self) -> np.ndarray:
        """Pose of ``base_frame`` in the URDF root; it must not depend on the modelled joints."""
        lo = np.where(np.isfinite(self.kin.lower), self.kin.lower, -np.pi)
        hi = np.where(np.isfinite(self.kin.upper), self.kin.upper, np.pi)
        poses = [self.kin.fk(v, self.config.base_frame) for v in (lo, hi, 0.5 * (lo + hi))]
        if any(np.abs(p[:3] - poses[0][:3]).max() > 1e-9 or G.quat_angle(p[3:], poses[0][3:]) > 1e-9
               for p in poses[1:]):
            raise ValueError(f"base_frame {self.config.base_frame!r} moves with the joints {self.joints}; it must "
                             f"be the robot base the state's EE pose is expressed in")
        return poses[0]

    # ------------------------------------------------------------------ interface shared with the world models
    def num_parameters(self) -> int:
        """No learned parameters."""
        return 0

    def encode(self, obs: dict) -> AnalyticalFKContext:
        """Read the measured joints from ``obs["state"]`` ``(B, S)`` (cameras are not needed and not read)."""
        state = check_obs(obs, None, self.embodiment.state_dim)["state"].double().cpu().numpy()
        joints = np.concatenate([state[:, self._state_index], np.broadcast_to(self._fixed, (len(state),
                                                                                            len(self._fixed)))], 1)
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
        deltas = emb.denormalize(a)[..., self._delta_actions]  # (B, N, H, Jd) physical per-step deltas
        q = np.repeat(context.joints[:, None, :], N, axis=1)  # (B, N, J)
        qs = np.empty((B, N, H, len(self.joints)))
        for h in range(H):  # sequential in time only: each step's clip depends on the previous target
            q = q.copy()
            q[..., self._delta_cols] += deltas[..., h, :]
            if self.config.clip_to_limits:
                q = np.clip(q, self.kin.lower, self.kin.upper)
            qs[:, :, h] = q
        ee_base = self.ee_in_base(qs)  # (B, N, H, 7)
        return torch.from_numpy(G.pose_compose(G.se2_to_pose(base), ee_base)).float()

    def predict(self, obs: dict, actions) -> torch.Tensor:
        """:meth:`encode` + :meth:`rollout`; ``(B, N, H, A) -> (B, N, H, 7)`` or ``(B, H, A) -> (B, H, 7)``."""
        context = self.encode(obs)
        a, single = check_actions(actions, self.config.horizon, self.embodiment.action_dim,
                                  batch=context.batch_size)
        traj = self.rollout(context, a)
        return traj.squeeze(1) if single else traj

    # ------------------------------------------------------------------ kinematics
    def ee_in_base(self, joints: np.ndarray) -> np.ndarray:
        """``(..., J)`` joint values (in :attr:`joints` order) to ``(..., 7)`` EE poses in ``base_frame``."""
        return G.pose_compose(self._base_inv, self.kin.fk_batch(joints))

    def ee_from_state(self, state) -> np.ndarray:
        """``(B, S)`` raw states to the ``(B, 7)`` EE pose FK gives for their measured joints (base frame)."""
        return self.ee_in_base(self.encode({"state": state}).joints)
