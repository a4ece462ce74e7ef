"""Planar base odometry: a constant-velocity Kalman filter (filterpy) fusing noisy pose measurements with the
commanded body twist.

A mobile base reports its pose ``(x, y, yaw)`` with noise (wheel odometry, markers, SLAM), and the controller
knows the twist it commanded, which the real base follows only approximately (velocity lag, wheel slip). The
filter's estimate is what the env reports as ``info["base_pose"]`` and as the base-twist entries of the state,
so what a policy or world model sees at training time matches what a real robot would give it at deployment.
The chunk-local frame ``B_t`` (paper, "Trajectory-Guided Action Generation") is anchored on this estimate.

Model (state ``s = [x, y, yaw, vx, vy, wz]``, velocities in the odometry/world frame)::

    predict:  s <- F s,  F = constant velocity over dt, white-noise acceleration (accel_std, yaw_accel_std)
    update 1: the commanded body twist rotated into the world frame is a pseudo-measurement of (vx, vy, wz)
    update 2: the measured pose, its yaw unwrapped to within pi of the estimate

Internally yaw is continuous (never wrapped), so the filter's linear update stays valid across +-pi;
:attr:`PlanarOdometryFilter.pose` reports it wrapped to ``[-pi, pi)``.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass

import numpy as np

from dt_gym.geometry import wrap_angle

__all__ = ["OdometryFilterConfig", "PlanarOdometryFilter"]


@dataclass
class OdometryFilterConfig:
    """Noise model of :class:`PlanarOdometryFilter` (standard deviations)."""

    dt: float = 0.1  # seconds between two filter steps (the control period)
    pose_std: float = 0.003  # m, std of the x / y pose measurement
    yaw_std: float = 0.003  # rad, std of the yaw measurement
    # The next four were tuned on expert episodes of the ARX LIFT envs (0.25 s lag, 5 % slip, 3 mm / 3 mrad noise).
    twist_std: float = 0.02  # m/s, how far the real linear velocity strays from the command (lag, slip)
    yaw_rate_std: float = 0.02  # rad/s, the same for the yaw rate
    accel_std: float = 0.5  # m/s^2, white-noise acceleration driving the constant-velocity model
    yaw_accel_std: float = 0.5  # rad/s^2, the same for yaw
    init_pose_std: float = 0.005  # m and rad, prior std of the pose at reset

    def __post_init__(self):
        for name, value in asdict(self).items():
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"OdometryFilterConfig.{name} must be a finite number > 0, got {value}")


def _check_vec3(x, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.shape != (3,):
        raise ValueError(f"PlanarOdometryFilter: {name} must have shape (3,), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"PlanarOdometryFilter: {name} contains NaN or inf: {x}")
    return x


class PlanarOdometryFilter:
    """Kalman filter over the planar base pose and world-frame velocity.

    Args:
        config: noise model; ``None`` uses :class:`OdometryFilterConfig` defaults.

    Example:
        >>> f = PlanarOdometryFilter()
        >>> f.reset([0.0, 0.0, 0.0])
        >>> pose, twist = f.step(measured_pose=[0.02, 0.0, 0.0], commanded_twist=[0.2, 0.0, 0.0])
        >>> pose.shape, twist.shape
        ((3,), (3,))
    """

    def __init__(self, config: OdometryFilterConfig | None = None):
        from filterpy.kalman import KalmanFilter  # imported here so `import dt_gym` stays light

        self.config = config or OdometryFilterConfig()
        c = self.config
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.F = np.eye(6)
        kf.F[0:3, 3:6] = c.dt * np.eye(3)
        kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])  # pose measurement
        kf.R = np.diag([c.pose_std**2, c.pose_std**2, c.yaw_std**2])
        # Discrete white-noise acceleration per axis: [[dt^4/4, dt^3/2], [dt^3/2, dt^2]] * var.
        q = np.zeros((6, 6))
        for axis, std in enumerate((c.accel_std, c.accel_std, c.yaw_accel_std)):
            var = std**2
            q[axis, axis] = var * c.dt**4 / 4
            q[axis, axis + 3] = q[axis + 3, axis] = var * c.dt**3 / 2
            q[axis + 3, axis + 3] = var * c.dt**2
        kf.Q = q
        self._H_twist = np.hstack([np.zeros((3, 3)), np.eye(3)])
        self._R_twist = np.diag([c.twist_std**2, c.twist_std**2, c.yaw_rate_std**2])
        self._kf = kf
        self.reset(np.zeros(3))

    # ------------------------------------------------------------------ API
    def reset(self, pose, twist=(0.0, 0.0, 0.0)) -> None:
        """Restart at planar ``pose`` ``(3,)`` (odometry frame) with body ``twist`` ``(3,)``."""
        pose, twist = _check_vec3(pose, "pose"), _check_vec3(twist, "twist")
        c = self.config
        self._kf.x = np.concatenate([pose, self._body_to_world(twist, pose[2])])
        self._kf.P = np.diag([c.init_pose_std**2] * 3 + [c.twist_std**2, c.twist_std**2, c.yaw_rate_std**2])

    def step(self, measured_pose, commanded_twist) -> tuple[np.ndarray, np.ndarray]:
        """Advance one period: predict, fuse the twist commanded over it, fuse the pose measured at its end.

        Args:
            measured_pose: ``(3,)`` noisy ``(x, y, yaw)`` in the odometry frame; yaw in any branch.
            commanded_twist: ``(3,)`` body twist ``(vx, vy, wz)`` commanded over the elapsed period.

        Returns:
            ``(pose, body_twist)``: the estimate, ``(3,)`` each (yaw wrapped to ``[-pi, pi)``).
        """
        z = _check_vec3(measured_pose, "measured_pose").copy()
        u = _check_vec3(commanded_twist, "commanded_twist")
        kf = self._kf
        kf.predict()
        kf.update(self._body_to_world(u, kf.x[2]), R=self._R_twist, H=self._H_twist)
        z[2] = kf.x[2] + wrap_angle(z[2] - kf.x[2])  # unwrap toward the estimate: no 2*pi jumps in the residual
        kf.update(z)
        return self.pose, self.body_twist

    @property
    def pose(self) -> np.ndarray:
        """``(3,)`` estimated ``(x, y, yaw)`` in the odometry frame, yaw in ``[-pi, pi)``."""
        x = self._kf.x[:3].copy()
        x[2] = wrap_angle(x[2])
        return x

    @property
    def body_twist(self) -> np.ndarray:
        """``(3,)`` estimated body twist ``(vx, vy, wz)``."""
        x = self._kf.x
        c, s = np.cos(x[2]), np.sin(x[2])
        return np.array([c * x[3] + s * x[4], -s * x[3] + c * x[4], x[5]])

    @property
    def covariance(self) -> np.ndarray:
        """``(6, 6)`` covariance of ``[x, y, yaw, vx, vy, wz]`` (world-frame velocities)."""
        return self._kf.P.copy()

    def get_state(self) -> dict:
        """Copy of the filter's state (mean and covariance), for save/restore."""
        return {"x": self._kf.x.copy(), "P": self._kf.P.copy()}

    def set_state(self, state: dict) -> None:
        """Restore a state returned by :meth:`get_state`."""
        x, P = np.asarray(state["x"], dtype=np.float64), np.asarray(state["P"], dtype=np.float64)
        if x.shape != (6,) or P.shape != (6, 6):
            raise ValueError(f"PlanarOdometryFilter.set_state: need x (6,) and P (6, 6), got {x.shape}, {P.shape}")
        self._kf.x, self._kf.P = x.copy(), P.copy()

    def __deepcopy__(self, memo):
        new = PlanarOdometryFilter(copy.deepcopy(self.config, memo))
        new.set_state(self.get_state())
        return new

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _body_to_world(twist: np.ndarray, yaw: float) -> np.ndarray:
        c, s = np.cos(yaw), np.sin(yaw)
        return np.array([c * twist[0] - s * twist[1], s * twist[0] + c * twist[1], twist[2]])
