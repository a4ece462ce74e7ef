"""PlanarOdometryFilter: it beats the raw measurements on a synthetic track, handles the yaw wrap, validates
input and round-trips its state."""

import numpy as np
import pytest

from dt_gym.envs.pybullet.odometry import OdometryFilterConfig, PlanarOdometryFilter
from dt_gym.geometry import integrate_planar_twist, wrap_angle

pytest.importorskip("filterpy", reason="filterpy is the filter's backend")

DT = 0.1


def synthetic_track(seed: int, steps: int = 300, yaw0: float = 0.0, slip: float = 0.05, lag_tau: float = 0.25):
    """Commanded twists, the true poses they produce under slip and a first-order lag, noisy measurements."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps)
    cmd = np.stack([0.15 * np.sin(t / 20), 0.12 * np.cos(t / 13), 0.4 * np.sin(t / 31)], axis=1)
    actual = cmd * (1 + slip * rng.standard_normal(cmd.shape))
    alpha = 1 - np.exp(-DT / lag_tau)
    lagged = np.zeros_like(actual)
    v = np.zeros(3)
    for k in range(steps):
        v = v + alpha * (actual[k] - v)
        lagged[k] = v
    true = integrate_planar_twist(np.array([0.3, -0.2, yaw0]), lagged, DT, substeps=4)
    meas = true + rng.normal(0.0, [0.003, 0.003, 0.003], true.shape)
    return cmd, lagged, true, meas


def run_filter(cmd, true, meas, config=None):
    f = PlanarOdometryFilter(config)
    f.reset(true[0])
    poses, twists = [], []
    for k in range(1, len(meas)):
        p, tw = f.step(meas[k], cmd[k])
        poses.append(p)
        twists.append(tw)
    return np.array(poses), np.array(twists)


def pos_err(a, b):
    return np.linalg.norm(a[:, :2] - b[:, :2], axis=1)


def test_filter_reduces_pose_error_versus_raw_measurements():
    cmd, lagged, true, meas = synthetic_track(seed=0)
    est, twists = run_filter(cmd, true, meas)
    raw_err, est_err = pos_err(meas[1:], true[1:]), pos_err(est, true[1:])
    assert est_err.mean() < 0.8 * raw_err.mean()
    raw_yaw = np.abs(wrap_angle(meas[1:, 2] - true[1:, 2])).mean()
    est_yaw = np.abs(wrap_angle(est[:, 2] - true[1:, 2])).mean()
    assert est_yaw < raw_yaw
    # the twist estimate follows the (lagged) true twist much better than a finite difference of raw poses
    tw_err = np.abs(twists[:, :2] - lagged[1:, :2]).mean()
    fd = np.diff(meas[:, :2], axis=0) / DT
    fd_body = np.stack([np.cos(true[1:, 2]) * fd[:, 0] + np.sin(true[1:, 2]) * fd[:, 1],
                        -np.sin(true[1:, 2]) * fd[:, 0] + np.cos(true[1:, 2]) * fd[:, 1]], axis=1)
    assert tw_err < 0.5 * np.abs(fd_body - lagged[1:, :2]).mean()


def test_yaw_wraps_without_jumps():
    cmd, _, true, meas = synthetic_track(seed=1, yaw0=np.pi - 0.05)
    meas[:, 2] = wrap_angle(meas[:, 2])  # measurements jump from +pi to -pi
    est, _ = run_filter(cmd, true, meas)
    assert np.all(est[:, 2] >= -np.pi) and np.all(est[:, 2] < np.pi)
    assert np.abs(wrap_angle(est[:, 2] - true[1:, 2])).max() < 0.02


def test_state_round_trip_gives_identical_continuation():
    cmd, _, true, meas = synthetic_track(seed=2, steps=40)
    f = PlanarOdometryFilter()
    f.reset(true[0])
    for k in range(1, 20):
        f.step(meas[k], cmd[k])
    saved = f.get_state()
    a = [f.step(meas[k], cmd[k])[0] for k in range(20, 40)]
    f.set_state(saved)
    b = [f.step(meas[k], cmd[k])[0] for k in range(20, 40)]
    np.testing.assert_array_equal(np.array(a), np.array(b))


def test_bad_input_raises():
    f = PlanarOdometryFilter()
    with pytest.raises(ValueError, match="measured_pose must have shape"):
        f.step(np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match="commanded_twist contains NaN"):
        f.step(np.zeros(3), [np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match="pose_std"):
        OdometryFilterConfig(pose_std=0.0)
    with pytest.raises(ValueError, match="set_state"):
        f.set_state({"x": np.zeros(3), "P": np.eye(3)})
