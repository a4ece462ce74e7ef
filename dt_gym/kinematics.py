"""Pinocchio kinematics on a URDF with named joints: forward kinematics and damped-least-squares IK.

Joint values are addressed by URDF joint name, never by Pinocchio's internal ordering. Continuous joints
(Pinocchio stores them as ``(cos, sin)``, so ``nq != nv``) are handled transparently: callers always pass and
receive plain angles. Poses are returned as ``[x, y, z, qw, qx, qy, qz]`` in the URDF root frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dt_gym.geometry import quat_from_xyzw, quat_to_xyzw

__all__ = ["RobotKinematics"]


class RobotKinematics:
    """Forward / inverse kinematics of one URDF, for a chosen ordered list of joints.

    Args:
        urdf: path of the URDF (only its kinematic tree is read; meshes are not needed).
        joints: the joint names, in the order of the value vectors passed to every method.
        ee_frame: default frame for :meth:`fk` and :meth:`ik`.

    Example:
        >>> from dt_gym.embodiment import ARX_LIFT
        >>> kin = RobotKinematics(ARX_LIFT.urdf_path(), ["lift", "joint1"], "ee_link")
        >>> kin.fk([0.1, 0.0]).shape
        (7,)
    """

    def __init__(self, urdf: str | Path, joints: Sequence[str], ee_frame: str):
        import pinocchio as pin  # imported here so `import dt_gym` stays light

        self._pin = pin
        urdf = Path(urdf)
        if not urdf.is_file():
            raise FileNotFoundError(f"RobotKinematics: URDF not found: {urdf}")
        self._args = (str(urdf), tuple(joints), ee_frame)
        self.model = pin.buildModelFromUrdf(str(urdf))
        self.data = self.model.createData()
        self.joints = tuple(joints)
        m = self.model
        missing = [j for j in self.joints if not m.existJointName(j)]
        if missing:
            raise KeyError(f"RobotKinematics: joints {missing} not in {urdf.name}")
        ids = [m.getJointId(j) for j in self.joints]
        self._iq = np.array([m.idx_qs[i] for i in ids])
        self._iv = np.array([m.idx_vs[i] for i in ids])
        self._continuous = np.array([m.nqs[i] == 2 for i in ids])
        if any(m.nqs[i] not in (1, 2) or m.nvs[i] != 1 for i in ids):
            raise ValueError("RobotKinematics: only 1-DoF joints are supported")
        lo, hi = m.lowerPositionLimit[self._iq].copy(), m.upperPositionLimit[self._iq].copy()
        lo[self._continuous], hi[self._continuous] = -np.inf, np.inf
        self.lower, self.upper = lo, hi
        self.ee_frame = ee_frame
        self._frame_ids: dict[str, int] = {}
        self._frame_id(ee_frame)
        self._q_neutral = pin.neutral(m)

    # Pinocchio models do not pickle; rebuilding from the URDF is cheap (milliseconds), so copies (deepcopy for EMA
    # weights, pickling into worker processes) rebuild instead.
    def __getstate__(self) -> tuple:
        return self._args

    def __setstate__(self, args: tuple) -> None:
        self.__init__(*args)

    # ------------------------------------------------------------------ configuration <-> named joint values
    def _frame_id(self, frame: str) -> int:
        if frame not in self._frame_ids:
            if not self.model.existFrame(frame):
                raise KeyError(f"RobotKinematics: frame {frame!r} not in the URDF")
            self._frame_ids[frame] = self.model.getFrameId(frame)
        return self._frame_ids[frame]

    def configuration(self, values: Sequence[float], base: np.ndarray | None = None) -> np.ndarray:
        """Pinocchio configuration vector for the named joint ``values``; other joints at neutral."""
        q = self._q_neutral.copy() if base is None else base.copy()
        v = np.asarray(values, dtype=np.float64)
        if v.shape != (len(self.joints),):
            raise ValueError(f"RobotKinematics: expected {len(self.joints)} joint values, got shape {v.shape}")
        rev = ~self._continuous
        q[self._iq[rev]] = v[rev]
        q[self._iq[self._continuous]] = np.cos(v[self._continuous])
        q[self._iq[self._continuous] + 1] = np.sin(v[self._continuous])
        return q

    def joint_values(self, q: np.ndarray) -> np.ndarray:
        v = q[self._iq].copy()
        c = self._continuous
        v[c] = np.arctan2(q[self._iq[c] + 1], q[self._iq[c]])
        return v

    # ------------------------------------------------------------------ forward kinematics
    def fk(self, values: Sequence[float], frame: str | None = None) -> np.ndarray:
        """``(7,)`` pose of ``frame`` (default: the EE frame) in the URDF root for joint ``values``."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, self.configuration(values))
        return self._pose(self.data.oMf[self._frame_id(frame or self.ee_frame)])

    def fk_batch(self, values: np.ndarray, frame: str | None = None) -> np.ndarray:
        """``(N, J)`` joint values to ``(N, 7)`` poses (Pinocchio FK is ~5 us per configuration)."""
        values = np.asarray(values, dtype=np.float64)
        out = np.empty((*values.shape[:-1], 7))
        flat_in, flat_out = values.reshape(-1, values.shape[-1]), out.reshape(-1, 7)
        for i, v in enumerate(flat_in):
            flat_out[i] = self.fk(v, frame)
        return out

    def _pose(self, M) -> np.ndarray:
        xyzq = self._pin.SE3ToXYZQUAT(M)
        return np.concatenate([xyzq[:3], quat_from_xyzw(xyzq[3:])])

    def _se3(self, pose) -> object:
        pose = np.asarray(pose, dtype=np.float64)
        return self._pin.XYZQUATToSE3(np.concatenate([pose[:3], quat_to_xyzw(pose[3:])]))

    # ------------------------------------------------------------------ inverse kinematics
    def ik(
        self,
        values: Sequence[float],
        target: Sequence[float],
        active: Sequence[str] | None = None,
        frame: str | None = None,
        iters: int = 80,
        damping: float = 1e-4,
        rot_weight: float = 0.3,
        tol: float = 1e-4,
        max_step: float = 0.3,
    ) -> tuple[np.ndarray, float, float]:
        """Damped-least-squares IK of ``frame`` to the ``target`` pose (7,), moving only ``active`` joints.

        The error is the body-frame SE(3) log ``log6(M^-1 T)`` with the LOCAL Jacobian; rotation is weighted by
        ``rot_weight`` (position is what matters most for grasping); steps are capped at ``max_step`` and joints
        clipped to their URDF limits.

        Returns:
            ``(solution, position_error_m, rotation_error_rad)`` with ``solution`` in the order of ``joints``.
        """
        pin, m, d = self._pin, self.model, self.data
        fid = self._frame_id(frame or self.ee_frame)
        T = self._se3(target)
        act = [self.joints.index(j) for j in (active if active is not None else self.joints)]
        iv = self._iv[act]
        W = np.diag([1.0, 1.0, 1.0, rot_weight, rot_weight, rot_weight])
        q = self.configuration(values)
        for _ in range(iters):
            pin.framesForwardKinematics(m, d, q)
            err = pin.log6(d.oMf[fid].actInv(T)).vector
            if np.linalg.norm(err[:3]) < tol and np.linalg.norm(err[3:]) < 10 * tol:
                break
            J = W @ pin.computeFrameJacobian(m, d, q, fid, pin.LOCAL)[:, iv]
            e = W @ err
            dq_act = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), e)
            n = np.linalg.norm(dq_act)
            if n > max_step:
                dq_act *= max_step / n
            dv = np.zeros(m.nv)
            dv[iv] = dq_act
            q = pin.integrate(m, q, dv)
            vals = np.clip(self.joint_values(q), self.lower, self.upper)
            q = self.configuration(vals, base=q)
        pin.framesForwardKinematics(m, d, q)
        err = pin.log6(d.oMf[fid].actInv(T)).vector
        return self.joint_values(q), float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
