"""Trajectory metrics: known values, quaternion normalization / double cover, broadcasting, types, bad input."""

import math

import numpy as np
import pytest
import torch

from dt_gym import geometry as G
from dt_gym.evaluation import trajectory_metrics as TM

H = 16


def random_trajectories(shape, seed=0):
    rng = np.random.default_rng(seed)
    pos = rng.normal(size=(*shape, H, 3))
    quat = G.quat_normalize(rng.normal(size=(*shape, H, 4)))
    return np.concatenate([pos, quat], -1)


def test_identical_trajectories_have_zero_error():
    t = random_trajectories((4,))
    errs = TM.trajectory_errors(t, t)
    for name in TM.METRIC_NAMES:
        assert errs[name].shape == (4,)
        np.testing.assert_allclose(errs[name], 0.0, atol=1e-6)


def test_known_position_errors():
    g = random_trajectories((2,))
    p = g.copy()
    p[..., 0] += 0.01 * np.arange(1, H + 1)  # error grows 1 cm per waypoint
    np.testing.assert_allclose(TM.xyz_ade(p, g), 0.01 * (H + 1) / 2)
    np.testing.assert_allclose(TM.xyz_fde(p, g), 0.01 * H)
    np.testing.assert_allclose(TM.angular_ade(p, g), 0.0, atol=1e-6)


def test_known_rotation_errors_and_geodesic_definition():
    g = random_trajectories((3,), seed=1)
    p = g.copy()
    p[..., 3:] = G.quat_mul(G.quat_from_axis_angle([0.3, -0.5, 0.8], math.radians(10.0)), g[..., 3:])
    np.testing.assert_allclose(TM.angular_ade(p, g), 10.0, rtol=1e-9)
    np.testing.assert_allclose(TM.geodesic_ade(p, g), math.sin(math.radians(5.0)) ** 2, rtol=1e-9)
    np.testing.assert_allclose(TM.xyz_ade(p, g), 0.0, atol=1e-12)


def test_quaternions_are_normalized_and_sign_aligned_first():
    g = random_trajectories((5,), seed=2)
    p = g + 0.05 * random_trajectories((5,), seed=3)
    scaled = p.copy()
    scaled[..., 3:] *= -3.0  # same rotations: scaled and on the other half of the double cover
    for name in TM.METRIC_NAMES:
        np.testing.assert_allclose(TM.trajectory_errors(scaled, g)[name], TM.trajectory_errors(p, g)[name],
                                   rtol=1e-9, atol=1e-12)
    aligned = TM.align_quaternions(scaled, g)
    np.testing.assert_allclose(np.linalg.norm(aligned[..., 3:], axis=-1), 1.0)
    assert np.all(np.sum(aligned[..., 3:] * g[..., 3:], -1) >= 0)
    np.testing.assert_allclose(aligned[..., :3], scaled[..., :3])


def test_broadcasting_candidates_against_a_plan_and_types():
    plan = torch.as_tensor(random_trajectories((2, 1), seed=4))
    cand = torch.as_tensor(random_trajectories((2, 30), seed=5), dtype=torch.float32)
    ade = TM.xyz_ade(cand, plan)
    assert isinstance(ade, torch.Tensor) and ade.shape == (2, 30)
    loop = torch.stack([TM.xyz_ade(cand[:, n], plan[:, 0]) for n in range(30)], 1)
    torch.testing.assert_close(ade, loop)
    cand.requires_grad_(True)
    TM.angular_ade(cand, plan).sum().backward()  # usable inside a differentiable score
    assert torch.isfinite(cand.grad).all()
    s = TM.summarize_errors(cand.detach().numpy(), plan.numpy())
    assert s["count"] == 60 and set(s) == {*TM.METRIC_NAMES, "count"}
    assert s["xyz_ade"] == pytest.approx(float(ade.mean()), rel=1e-5)


def test_bad_inputs_raise():
    g = random_trajectories((2,))
    with pytest.raises(ValueError, match=r"pred must be a float \(\.\.\., H, 7\) trajectory"):
        TM.xyz_ade(g[..., :6], g)
    bad = g.copy()
    bad[0, 3, 1] = np.nan
    with pytest.raises(ValueError, match="target contains NaN or inf"):
        TM.xyz_ade(g, bad)
    zero = g.copy()
    zero[1, 2, 3:] = 0.0
    with pytest.raises(ValueError, match="pred contains a zero quaternion"):
        TM.angular_ade(zero, g)
    with pytest.raises(ValueError, match="horizons differ"):
        TM.xyz_fde(g[:, :8], g)
    with pytest.raises(ValueError, match="do not broadcast"):
        TM.xyz_ade(random_trajectories((3,)), g)
