"""Rigid-body geometry in numpy: quaternions, SE(3) poses, planar SE(2) poses and the paper's frames.

Conventions (the whole library uses them; simulators are converted at their borders):

* Quaternions are ``(w, x, y, z)``, Hamilton product, active rotations. PyBullet and Pinocchio's
  ``SE3ToXYZQUAT`` use ``(x, y, z, w)``: convert with :func:`quat_from_xyzw` / :func:`quat_to_xyzw`.
  SAPIEN / ManiSkill already use ``(w, x, y, z)``.
* A pose is a 7-vector ``[x, y, z, qw, qx, qy, qz]``: the frame's origin and orientation in its parent.
  ``pose_compose(a, b)`` is ``a * b`` (apply ``b`` first, then ``a``): ``T_world_ee = T_world_base * T_base_ee``.
* A planar pose is ``[x, y, yaw]`` (SE(2)); a planar body twist is ``[vx, vy, wz]`` in the body frame.
* The chunk-local frame ``B_t`` (paper, Sec. "Trajectory-Guided Action Generation") is the robot base pose at
  the replanning step ``t``, lifted to SE(3) with z = 0 and held fixed over the horizon.

Every function broadcasts over leading dimensions: a ``(..., 4)`` quaternion array, a ``(..., 7)`` pose array.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "quat_normalize",
    "quat_mul",
    "quat_conjugate",
    "quat_inverse",
    "quat_align_sign",
    "quat_angle",
    "quat_apply",
    "quat_from_axis_angle",
    "quat_from_yaw",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_from_xyzw",
    "quat_to_xyzw",
    "identity_pose",
    "pose_compose",
    "pose_inverse",
    "pose_apply",
    "pose_to_matrix",
    "matrix_to_pose",
    "wrap_angle",
    "se2_compose",
    "se2_inverse",
    "se2_to_pose",
    "pose_to_se2",
    "to_chunk_local",
    "base_to_world",
    "integrate_planar_twist",
    "chunk_targets",
]

_EPS = 1e-12


def _as_float(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


# --------------------------------------------------------------------------- quaternions (w, x, y, z)
def quat_normalize(q) -> np.ndarray:
    """Unit quaternion(s). Raises ``ValueError`` on a zero-norm or non-finite quaternion."""
    q = _as_float(q)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(n)) or np.any(n < _EPS):
        raise ValueError("quat_normalize: quaternion with zero norm or NaN/inf entries")
    return q / n


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product ``a * b`` of ``(..., 4)`` quaternions (apply ``b`` first)."""
    a, b = _as_float(a), _as_float(b)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q) -> np.ndarray:
    q = _as_float(q)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_inverse(q) -> np.ndarray:
    """Inverse of a (not necessarily unit) quaternion."""
    q = _as_float(q)
    return quat_conjugate(q) / np.sum(q * q, axis=-1, keepdims=True)


def quat_align_sign(q, ref) -> np.ndarray:
    """Flip ``q`` to ``-q`` where ``dot(q, ref) < 0``, so both lie on the same half of the double cover."""
    q, ref = _as_float(q), _as_float(ref)
    sign = np.where(np.sum(q * ref, axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
    return q * sign


def quat_angle(a, b) -> np.ndarray:
    """Geodesic angle (radians, in [0, pi]) between the rotations of unit quaternions ``a`` and ``b``.

    Uses ``2 * atan2(|vec(a^-1 b)|, |w(a^-1 b)|)``, which is exact near 0 and indifferent to ``q`` vs ``-q``.
    """
    d = quat_mul(quat_conjugate(a), b)
    return 2.0 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1), np.abs(d[..., 0]))


def quat_apply(q, v) -> np.ndarray:
    """Rotate ``(..., 3)`` vectors ``v`` by unit quaternions ``q``."""
    q, v = _as_float(q), _as_float(v)
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_from_axis_angle(axis, angle) -> np.ndarray:
    axis = _as_float(axis)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * _as_float(angle)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def quat_from_yaw(yaw) -> np.ndarray:
    """Rotation about +z by ``yaw`` radians."""
    half = 0.5 * _as_float(yaw)
    z = np.zeros_like(half)
    return np.stack([np.cos(half), z, z, np.sin(half)], axis=-1)


def quat_to_matrix(q) -> np.ndarray:
    """``(..., 4)`` unit quaternions to ``(..., 3, 3)`` rotation matrices."""
    w, x, y, z = np.moveaxis(quat_normalize(q), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def matrix_to_quat(R) -> np.ndarray:
    """``(..., 3, 3)`` rotation matrices to unit quaternions with ``w >= 0`` (Shepperd's method, vectorised)."""
    R = _as_float(R)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    # Four candidate solutions, each stable when its pivot (w, x, y or z) is the largest.
    cands = []
    s = 2.0 * np.sqrt(np.maximum(1.0 + tr, _EPS))
    cands.append([0.25 * s, (R[..., 2, 1] - R[..., 1, 2]) / s, (R[..., 0, 2] - R[..., 2, 0]) / s,
                  (R[..., 1, 0] - R[..., 0, 1]) / s])
    s = 2.0 * np.sqrt(np.maximum(1.0 + m00 - m11 - m22, _EPS))
    cands.append([(R[..., 2, 1] - R[..., 1, 2]) / s, 0.25 * s, (R[..., 0, 1] + R[..., 1, 0]) / s,
                  (R[..., 0, 2] + R[..., 2, 0]) / s])
    s = 2.0 * np.sqrt(np.maximum(1.0 + m11 - m00 - m22, _EPS))
    cands.append([(R[..., 0, 2] - R[..., 2, 0]) / s, (R[..., 0, 1] + R[..., 1, 0]) / s, 0.25 * s,
                  (R[..., 1, 2] + R[..., 2, 1]) / s])
    s = 2.0 * np.sqrt(np.maximum(1.0 + m22 - m00 - m11, _EPS))
    cands.append([(R[..., 1, 0] - R[..., 0, 1]) / s, (R[..., 0, 2] + R[..., 2, 0]) / s,
                  (R[..., 1, 2] + R[..., 2, 1]) / s, 0.25 * s])
    cands = np.stack([np.stack(c, axis=-1) for c in cands], axis=0)  # (4, ..., 4)
    k = np.argmax(np.stack([tr, m00, m11, m22], axis=0), axis=0)  # (...)
    q = np.take_along_axis(cands, k[None, ..., None], axis=0)[0]
    q = quat_normalize(q)
    return np.where(q[..., :1] < 0, -q, q)


def quat_from_xyzw(q_xyzw) -> np.ndarray:
    """PyBullet / Pinocchio ``(x, y, z, w)`` to the library's ``(w, x, y, z)``."""
    q = _as_float(q_xyzw)
    return np.concatenate([q[..., 3:4], q[..., :3]], axis=-1)


def quat_to_xyzw(q_wxyz) -> np.ndarray:
    """The library's ``(w, x, y, z)`` to PyBullet / Pinocchio ``(x, y, z, w)``."""
    q = _as_float(q_wxyz)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


# --------------------------------------------------------------------------- SE(3) poses [x, y, z, qw, qx, qy, qz]
def identity_pose(shape: tuple[int, ...] = ()) -> np.ndarray:
    p = np.zeros((*shape, 7))
    p[..., 3] = 1.0
    return p


def pose_compose(a, b) -> np.ndarray:
    """``a * b`` for ``(..., 7)`` poses: the pose of frame ``b`` (given in ``a``) expressed in ``a``'s parent."""
    a, b = _as_float(a), _as_float(b)
    p = a[..., :3] + quat_apply(a[..., 3:], b[..., :3])
    q = quat_mul(a[..., 3:], b[..., 3:])
    return np.concatenate([p, q], axis=-1)


def pose_inverse(a) -> np.ndarray:
    a = _as_float(a)
    qi = quat_conjugate(a[..., 3:])
    return np.concatenate([-quat_apply(qi, a[..., :3]), qi], axis=-1)


def pose_apply(a, points) -> np.ndarray:
    """Map ``(..., 3)`` points from pose ``a``'s frame into its parent frame."""
    a = _as_float(a)
    return a[..., :3] + quat_apply(a[..., 3:], _as_float(points))


def pose_to_matrix(a) -> np.ndarray:
    a = _as_float(a)
    T = np.zeros((*a.shape[:-1], 4, 4))
    T[..., :3, :3] = quat_to_matrix(a[..., 3:])
    T[..., :3, 3] = a[..., :3]
    T[..., 3, 3] = 1.0
    return T


def matrix_to_pose(T) -> np.ndarray:
    T = _as_float(T)
    return np.concatenate([T[..., :3, 3], matrix_to_quat(T[..., :3, :3])], axis=-1)


# --------------------------------------------------------------------------- SE(2) planar poses [x, y, yaw]
def wrap_angle(a) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (_as_float(a) + np.pi) % (2.0 * np.pi) - np.pi


def se2_compose(a, b) -> np.ndarray:
    """``a * b`` for planar poses ``(..., 3)``."""
    a, b = _as_float(a), _as_float(b)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def se2_inverse(a) -> np.ndarray:
    a = _as_float(a)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -(c * a[..., 0] + s * a[..., 1])
    y = -(-s * a[..., 0] + c * a[..., 1])
    return np.stack([x, y, wrap_angle(-a[..., 2])], axis=-1)


def se2_to_pose(b) -> np.ndarray:
    """Planar pose ``(..., 3)`` lifted to an SE(3) pose ``(..., 7)`` at z = 0."""
    b = _as_float(b)
    z = np.zeros_like(b[..., :1])
    return np.concatenate([b[..., :2], z, quat_from_yaw(b[..., 2])], axis=-1)


def pose_to_se2(a) -> np.ndarray:
    """Project an SE(3) pose onto the plane: ``(x, y, yaw)`` with yaw of the rotated x axis."""
    a = _as_float(a)
    x_axis = quat_apply(a[..., 3:], np.broadcast_to([1.0, 0.0, 0.0], a[..., :3].shape))
    return np.stack([a[..., 0], a[..., 1], np.arctan2(x_axis[..., 1], x_axis[..., 0])], axis=-1)


# --------------------------------------------------------------------------- the paper's frames
def to_chunk_local(ee_world, base_pose_t) -> np.ndarray:
    """Express world-frame EE poses ``(T, 7)`` in the chunk-local frame ``B_t``.

    Args:
        ee_world: ``(..., T, 7)`` end-effector poses in the odometry (world) frame.
        base_pose_t: ``(..., 3)`` planar base pose ``(x, y, yaw)`` at the replanning step ``t``.

    Returns:
        ``(..., T, 7)`` poses in ``B_t`` (fixed over the horizon), with unit quaternions.
    """
    ee_world = _as_float(ee_world)
    B_inv = pose_inverse(se2_to_pose(base_pose_t))[..., None, :]
    return pose_compose(B_inv, ee_world)


def base_to_world(ee_base, base_pose) -> np.ndarray:
    """EE poses given in the instantaneous base frame ``(..., 7)`` to the odometry frame, given the planar base
    poses ``(..., 3)`` at the same instants."""
    return pose_compose(se2_to_pose(base_pose), ee_base)


def integrate_planar_twist(pose0, twists, control_dt: float, substeps: int = 1, method: str = "euler"):
    """Integrate body-frame planar twists held for one control period each.

    This is the base half of the open-loop kinematic rollout the paper's FK baseline uses.

    Args:
        pose0: ``(..., 3)`` planar pose ``(x, y, yaw)`` before the first action.
        twists: ``(..., T, 3)`` body twists ``(vx, vy, wz)``; a differential-drive base (Fetch: forward
            velocity + yaw rate) passes ``vy = 0``.
        control_dt: control period in seconds (0.1 for the ARX analogue, 0.05 for Fetch).
        substeps: number of integration sub-steps per control period (the simulator's physics steps per
            control step, e.g. 24 for 240 Hz physics at 10 Hz control).
        method: ``"euler"`` reproduces a simulator that rotates the body twist with the yaw at the start of each
            sub-step (ARX analogue: every 1/240 s; ManiSkill's Fetch base controller: once per control step,
            i.e. ``substeps=1``); ``"exact"`` applies the closed-form SE(2) exponential of each sub-step's
            constant twist (equal for any ``substeps``).

    Returns:
        ``(..., T, 3)`` planar poses after each action (``out[..., h, :]`` is the pose after action ``h``).
    """
    if substeps < 1:
        raise ValueError(f"integrate_planar_twist: substeps must be >= 1, got {substeps}")
    if method not in ("euler", "exact"):
        raise ValueError(f"integrate_planar_twist: method must be 'euler' or 'exact', got {method!r}")
    pose = _as_float(pose0).copy()
    twists = _as_float(twists)
    if twists.shape[-1] != 3:
        raise ValueError(f"integrate_planar_twist: twists must be (..., T, 3), got {twists.shape}")
    h = control_dt / substeps
    out = np.empty(np.broadcast_shapes(pose.shape[:-1] + (1, 3), twists.shape))
    for t in range(twists.shape[-2]):
        vx, vy, wz = np.moveaxis(twists[..., t, :], -1, 0)
        for _ in range(substeps):
            yaw = pose[..., 2]
            if method == "euler":
                dx, dy, dth = vx * h, vy * h, wz * h
            else:
                # SE(2) exponential of a constant body twist over h (with the small-angle limit).
                th = wz * h
                small = np.abs(th) < 1e-9
                th_safe = np.where(small, 1.0, th)
                a = np.where(small, 1.0 - th**2 / 6.0, np.sin(th_safe) / th_safe)
                b = np.where(small, th / 2.0, (1.0 - np.cos(th_safe)) / th_safe)
                dx, dy, dth = (a * vx - b * vy) * h, (b * vx + a * vy) * h, th
            c, s = np.cos(yaw), np.sin(yaw)
            pose = np.stack([pose[..., 0] + c * dx - s * dy, pose[..., 1] + s * dx + c * dy, yaw + dth], axis=-1)
        out[..., t, :] = pose
    out[..., 2] = wrap_angle(out[..., 2])
    return out


def chunk_targets(ee_pose_base, base_pose, t: int, horizon: int) -> np.ndarray:
    """Executed EE trajectory of the chunk starting at step ``t``, in ``B_t``, with the paper's one-step offset.

    The recording convention is ManiSkill's: observation ``i`` is seen *before* action ``i``, so an episode of
    ``T`` actions has ``T + 1`` observations. The target waypoint ``h`` is the pose observed after executing
    action ``a_{t+h}``, i.e. observation ``t + h + 1`` (paper, Stage II training).

    Args:
        ee_pose_base: ``(T + 1, 7)`` EE pose in the instantaneous base frame at every observation.
        base_pose: ``(T + 1, 3)`` planar odometry pose at every observation.
        t: replanning step, ``0 <= t`` and ``t + horizon <= T``.
        horizon: ``H``.

    Returns:
        ``(H, 7)`` poses in ``B_t``.
    """
    n_obs = len(ee_pose_base)
    if len(base_pose) != n_obs:
        raise ValueError(f"chunk_targets: {len(base_pose)} base poses for {n_obs} EE poses")
    if t < 0 or t + horizon > n_obs - 1:
        raise ValueError(f"chunk_targets: window [{t}, {t + horizon}) needs observations up to {t + horizon}, "
                         f"have {n_obs} (episode of {n_obs - 1} actions)")
    sl = slice(t + 1, t + horizon + 1)
    world = base_to_world(ee_pose_base[sl], base_pose[sl])
    return to_chunk_local(world, base_pose[t])
