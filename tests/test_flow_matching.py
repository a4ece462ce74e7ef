"""The shared flow-matching helper: interpolant, Euler integration and pi0's Beta time sampling."""

import math

import pytest
import torch

from dt_gym.models.flow_matching import (
    euler_integrate,
    interpolate,
    sample_beta,
    sample_time_beta,
    time_embedding,
    tree_map,
)


def test_constant_velocity_integrates_exactly():
    g = torch.Generator().manual_seed(0)
    x1 = {"trajectory": torch.randn(3, 16, 7, generator=g), "actions": torch.randn(3, 16, 11, generator=g)}
    c = {k: torch.randn(v.shape, generator=g) for k, v in x1.items()}
    times = []

    def v(x, t):
        times.append(t.clone())
        return c

    for K in (1, 3, 10):
        times.clear()
        x0 = euler_integrate(v, x1, K)
        for k in x1:
            torch.testing.assert_close(x0[k], x1[k] - c[k], atol=1e-5, rtol=0)  # float32 rounding of K adds
        # exactly K calls at t_k = 1 - k / K, one time per sample, shared by both streams
        assert len(times) == K
        assert all(t.shape == (3,) for t in times)
        assert [float(t[0]) for t in times] == pytest.approx([1 - k / K for k in range(K)], abs=1e-7)


def test_euler_matches_closed_form_for_linear_field():
    # dx/dt = x integrated backwards from t=1 to 0 with K Euler steps: x0 = x1 * (1 - 1/K)^K.
    x1 = torch.tensor([[1.0, -2.0]])
    for K in (1, 4, 10):
        x0 = euler_integrate(lambda x, t: x, x1, K)
        torch.testing.assert_close(x0, x1 * (1 - 1 / K) ** K)


def test_euler_on_tuple_and_bad_steps():
    x1 = (torch.ones(2, 3), torch.zeros(2, 1))
    x0 = euler_integrate(lambda x, t: (torch.ones_like(x[0]), -torch.ones_like(x[1])), x1, 5)
    assert isinstance(x0, tuple)
    torch.testing.assert_close(x0[0], torch.zeros(2, 3))
    torch.testing.assert_close(x0[1], torch.ones(2, 1))
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match="num_steps"):
            euler_integrate(lambda x, t: x, x1, bad)
    with pytest.raises(ValueError, match="batch"):
        euler_integrate(lambda x, t: x, (torch.ones(2, 3), torch.ones(3, 3)), 2)


def test_interpolate_convention():
    g = torch.Generator().manual_seed(1)
    x = {"a": torch.randn(4, 5, 2, generator=g), "b": torch.randn(4, 3, generator=g)}
    n = {k: torch.randn(v.shape, generator=g) for k, v in x.items()}
    t = torch.tensor([0.0, 1.0, 0.25, 0.5])
    x_t, u_t = interpolate(x, n, t)
    for k in x:
        torch.testing.assert_close(x_t[k][0], x[k][0])  # t = 0 is data
        torch.testing.assert_close(x_t[k][1], n[k][1])  # t = 1 is noise
        torch.testing.assert_close(u_t[k], n[k] - x[k])
    # u_t is the time derivative of x_t (finite difference along t, same noise)
    eps = 1e-3
    x_t2, _ = interpolate(x, n, t + eps)
    for k in x:
        torch.testing.assert_close((x_t2[k] - x_t[k]) / eps, u_t[k], atol=2e-3, rtol=0)
    with pytest.raises(ValueError, match="t must have shape"):
        interpolate(x, n, torch.zeros(3))
    with pytest.raises(ValueError, match="noise shape"):
        interpolate(torch.zeros(2, 3), torch.zeros(2, 4), torch.zeros(2))
    with pytest.raises(ValueError, match="keys differ"):
        interpolate(x, {"a": n["a"]}, t)


def test_beta_time_range_mean_and_distribution():
    g = torch.Generator().manual_seed(0)
    t = sample_time_beta(200_000, g)
    assert t.shape == (200_000,) and t.dtype == torch.float32
    assert float(t.min()) >= 0.001 and float(t.max()) <= 1.0
    # mean of Beta(1.5, 1) is 0.6, mapped by * 0.999 + 0.001
    assert float(t.mean()) == pytest.approx(0.001 + 0.999 * 0.6, abs=3e-3)
    # Beta(1.5, 1) has CDF u^1.5: compare the empirical CDF of u = (t - 0.001) / 0.999
    u = (t - 0.001) / 0.999
    for q in (0.1, 0.3, 0.5, 0.7, 0.9):
        assert float((u <= q).float().mean()) == pytest.approx(q**1.5, abs=5e-3)


@pytest.mark.parametrize("alpha,beta", [(0.5, 2.0), (2.0, 5.0), (1.0, 1.0)])
def test_beta_sampler_moments(alpha, beta):
    x = sample_beta((100_000,), alpha, beta, torch.Generator().manual_seed(3))
    mean = alpha / (alpha + beta)
    var = alpha * beta / ((alpha + beta) ** 2 * (alpha + beta + 1))
    assert float(x.mean()) == pytest.approx(mean, abs=4e-3)
    assert float(x.var()) == pytest.approx(var, rel=0.05)
    assert float(x.min()) >= 0.0 and float(x.max()) <= 1.0


def test_beta_sampling_is_seeded():
    a = sample_time_beta(64, torch.Generator().manual_seed(7))
    b = sample_time_beta(64, torch.Generator().manual_seed(7))
    c = sample_time_beta(64, torch.Generator().manual_seed(8))
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    with pytest.raises(ValueError):
        sample_time_beta(4, None, alpha=0.0)
    with pytest.raises(ValueError):
        sample_time_beta(4, None, scale=0.9, offset=0.2)


def test_time_embedding():
    t = torch.tensor([0.0, 0.5, 1.0])
    e = time_embedding(t, 16)
    assert e.shape == (3, 16)
    torch.testing.assert_close(e[0], torch.cat([torch.zeros(8), torch.ones(8)]))  # sin(0) = 0, cos(0) = 1
    # the longest period is 4: its sin component is sin(2 pi t / 4)
    assert float(e[1, 7]) == pytest.approx(math.sin(2 * math.pi * 0.5 / 4.0), abs=1e-6)
    with pytest.raises(ValueError):
        time_embedding(t, 15)


def test_tree_map_structures():
    out = tree_map(lambda a, b: a + b, {"x": (torch.ones(1), [torch.ones(2)])}, {"x": (torch.ones(1), [torch.ones(2)])})
    assert isinstance(out["x"], tuple) and isinstance(out["x"][1], list)
    torch.testing.assert_close(out["x"][1][0], torch.full((2,), 2.0))
    with pytest.raises(TypeError):
        tree_map(lambda a: a, {"x": 1.0})
