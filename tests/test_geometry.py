"""Property tests for dt_gym.geometry (numpy) and its torch twins."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dt_gym import geometry as G
from dt_gym import geometry_torch as GT

settings.register_profile("dt_gym", max_examples=60, deadline=None, derandomize=True)
settings.load_profile("dt_gym")

finite = st.floats(-1.0, 1.0, allow_nan=False, width=64)
coords = st.floats(-3.0, 3.0, allow_nan=False, width=64)
raw_quats = arrays(np.float64, (4,), elements=finite).filter(lambda q: np.linalg.norm(q) > 1e-2)
points = arrays(np.float64, (3,), elements=coords)
planar = st.tuples(coords, coords, st.floats(-math.pi, math.pi, width=64)).map(np.array)


@st.composite
def poses(draw):
    return np.concatenate([draw(points), G.quat_normalize(draw(raw_quats))])


def same_rotation(a, b, tol=1e-9):
    return abs(abs(float(np.dot(G.quat_normalize(a), G.quat_normalize(b)))) - 1.0) < tol


@given(raw_quats)
def test_normalize_is_unit_and_idempotent(q):
    u = G.quat_normalize(q)
    assert np.isclose(np.linalg.norm(u), 1.0)
    np.testing.assert_allclose(G.quat_normalize(u), u, atol=1e-12)


def test_normalize_rejects_zero_and_nan():
    with pytest.raises(ValueError, match="zero norm"):
        G.quat_normalize([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="NaN"):
        G.quat_normalize([np.nan, 0.0, 0.0, 1.0])


@given(raw_quats)
def test_inverse_gives_identity(q):
    np.testing.assert_allclose(G.quat_mul(q, G.quat_inverse(q)), [1, 0, 0, 0], atol=1e-9)


@given(raw_quats, raw_quats, raw_quats)
def test_mul_is_associative(a, b, c):
    np.testing.assert_allclose(G.quat_mul(G.quat_mul(a, b), c), G.quat_mul(a, G.quat_mul(b, c)), atol=1e-9)


@given(raw_quats, raw_quats)
def test_mul_matches_matrix_product(a, b):
    a, b = G.quat_normalize(a), G.quat_normalize(b)
    np.testing.assert_allclose(G.quat_to_matrix(G.quat_mul(a, b)), G.quat_to_matrix(a) @ G.quat_to_matrix(b),
                               atol=1e-9)


@given(raw_quats)
def test_matrix_round_trip(q):
    q = G.quat_normalize(q)
    q2 = G.matrix_to_quat(G.quat_to_matrix(q))
    assert q2[0] >= 0
    assert same_rotation(q, q2)


@given(raw_quats, points)
def test_apply_matches_matrix(q, v):
    q = G.quat_normalize(q)
    np.testing.assert_allclose(G.quat_apply(q, v), G.quat_to_matrix(q) @ v, atol=1e-9)


@given(raw_quats, raw_quats)
def test_sign_alignment(q, ref):
    q, ref = G.quat_normalize(q), G.quat_normalize(ref)
    a = G.quat_align_sign(q, ref)
    assert np.dot(a, ref) >= 0
    assert same_rotation(a, q)
    np.testing.assert_allclose(G.quat_align_sign(-q, ref), a, atol=1e-12)


@given(raw_quats, raw_quats)
def test_angle_is_symmetric_double_cover_invariant_and_bounded(a, b):
    a, b = G.quat_normalize(a), G.quat_normalize(b)
    ang = G.quat_angle(a, b)
    assert 0.0 <= ang <= math.pi + 1e-12
    assert np.isclose(ang, G.quat_angle(b, a), atol=1e-9)
    assert np.isclose(ang, G.quat_angle(a, -b), atol=1e-9)
    R = G.quat_to_matrix(a).T @ G.quat_to_matrix(b)
    ref = math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1))
    assert np.isclose(ang, ref, atol=1e-6)


def test_axis_angle_and_yaw():
    q = G.quat_from_axis_angle([0, 0, 1], 0.7)
    np.testing.assert_allclose(q, G.quat_from_yaw(0.7))
    assert np.isclose(G.quat_angle([1, 0, 0, 0], q), 0.7)


@given(raw_quats)
def test_xyzw_round_trip(q):
    np.testing.assert_array_equal(G.quat_from_xyzw(G.quat_to_xyzw(q)), np.asarray(q, float))
    assert G.quat_to_xyzw([1.0, 2.0, 3.0, 4.0]).tolist() == [2.0, 3.0, 4.0, 1.0]


@given(poses(), poses(), poses())
def test_pose_compose_associative(a, b, c):
    np.testing.assert_allclose(G.pose_compose(G.pose_compose(a, b), c), G.pose_compose(a, G.pose_compose(b, c)),
                               atol=1e-9)


@given(poses())
def test_pose_inverse(a):
    for e in (G.pose_compose(a, G.pose_inverse(a)), G.pose_compose(G.pose_inverse(a), a)):
        np.testing.assert_allclose(e[:3], 0.0, atol=1e-9)
        assert same_rotation(e[3:], [1, 0, 0, 0])


@given(poses(), poses(), points)
def test_pose_apply_and_matrix(a, b, p):
    T = G.pose_to_matrix(a) @ G.pose_to_matrix(b)
    ab = G.pose_compose(a, b)
    np.testing.assert_allclose(G.pose_to_matrix(ab), T, atol=1e-9)
    np.testing.assert_allclose(G.pose_apply(ab, p), G.pose_apply(a, G.pose_apply(b, p)), atol=1e-9)
    back = G.matrix_to_pose(G.pose_to_matrix(a))
    np.testing.assert_allclose(back[:3], a[:3], atol=1e-9)
    assert same_rotation(back[3:], a[3:])


@given(planar, planar)
def test_se2_compose_inverse_and_lift(a, b):
    e = G.se2_compose(a, G.se2_inverse(a))
    np.testing.assert_allclose(e[:2], 0.0, atol=1e-9)
    assert abs(G.wrap_angle(e[2])) < 1e-9
    lifted = G.pose_compose(G.se2_to_pose(a), G.se2_to_pose(b))
    expect = G.se2_to_pose(G.se2_compose(a, b))
    np.testing.assert_allclose(lifted[:3], expect[:3], atol=1e-9)
    assert same_rotation(lifted[3:], expect[3:])
    back = G.pose_to_se2(G.se2_to_pose(a))
    np.testing.assert_allclose(back[:2], a[:2], atol=1e-12)
    assert abs(G.wrap_angle(back[2] - a[2])) < 1e-9


@given(arrays(np.float64, (5, 7), elements=coords), planar)
def test_chunk_local_round_trip(raw, base):
    ee = raw.copy()
    ee[:, 3:] = G.quat_normalize(ee[:, 3:] + np.array([2.0, 0, 0, 0]))
    local = G.to_chunk_local(ee, base)
    world = G.base_to_world(local, np.broadcast_to(base, (5, 3)))
    np.testing.assert_allclose(world[:, :3], ee[:, :3], atol=1e-9)
    assert all(same_rotation(w, e) for w, e in zip(world[:, 3:], ee[:, 3:]))


def test_chunk_local_of_base_frame_pose_is_identity_frame():
    base = np.array([1.0, -2.0, 0.8])
    ee_world = G.base_to_world(np.array([[0.4, 0.1, 0.9, 1, 0, 0, 0]]), base)
    np.testing.assert_allclose(G.to_chunk_local(ee_world, base), [[0.4, 0.1, 0.9, 1, 0, 0, 0]], atol=1e-12)


@given(planar, arrays(np.float64, (6, 3), elements=st.floats(-0.5, 0.5, width=64)), st.integers(1, 30))
def test_exact_integration_is_substep_invariant(pose0, tw, n):
    one = G.integrate_planar_twist(pose0, tw, 0.1, substeps=1, method="exact")
    many = G.integrate_planar_twist(pose0, tw, 0.1, substeps=n, method="exact")
    np.testing.assert_allclose(one, many, atol=1e-9)


def test_euler_converges_to_exact_and_arc_is_exact():
    tw = np.tile([0.2, 0.05, 0.45], (16, 1))
    exact = G.integrate_planar_twist([0.3, -0.1, 0.2], tw, 0.1, method="exact")
    coarse = G.integrate_planar_twist([0.3, -0.1, 0.2], tw, 0.1, substeps=1)
    fine = G.integrate_planar_twist([0.3, -0.1, 0.2], tw, 0.1, substeps=240)
    assert np.abs(fine - exact).max() < np.abs(coarse - exact).max() / 50
    # constant twist -> circular arc of radius |v| / wz around a fixed centre
    v, w = np.hypot(0.2, 0.05), 0.45
    r = G.integrate_planar_twist([0.0, 0.0, 0.0], np.tile([v, 0.0, w], (20, 1)), 0.1, method="exact")
    np.testing.assert_allclose(np.hypot(r[:, 0], r[:, 1] - v / w), v / w, atol=1e-12)


def test_integration_batched_matches_loop():
    rng = np.random.default_rng(0)
    p0, tw = rng.normal(size=(4, 3)), rng.normal(size=(4, 7, 3)) * 0.2
    batched = G.integrate_planar_twist(p0, tw, 0.05, substeps=2)
    for i in range(4):
        np.testing.assert_allclose(batched[i], G.integrate_planar_twist(p0[i], tw[i], 0.05, substeps=2))
    with pytest.raises(ValueError, match="substeps"):
        G.integrate_planar_twist(p0, tw, 0.05, substeps=0)


def test_chunk_targets_one_step_offset():
    T = 10
    base = np.stack([np.arange(T + 1) * 0.1, np.zeros(T + 1), np.zeros(T + 1)], axis=1)
    ee = np.tile([0.5, 0.0, 1.0, 1, 0, 0, 0], (T + 1, 1)).astype(float)
    tr = G.chunk_targets(ee, base, t=2, horizon=4)
    # waypoint h is observation t + h + 1: the base has advanced (h + 1) * 0.1 since B_t
    np.testing.assert_allclose(tr[:, 0], 0.5 + 0.1 * np.arange(1, 5), atol=1e-12)
    with pytest.raises(ValueError, match="window"):
        G.chunk_targets(ee, base, t=7, horizon=4)


@given(raw_quats, raw_quats, points)
def test_torch_twins_match_numpy(a, b, v):
    a, b = G.quat_normalize(a), G.quat_normalize(b)
    ta, tb, tv = (torch.tensor(x) for x in (a, b, v))
    np.testing.assert_allclose(GT.quat_mul(ta, tb).numpy(), G.quat_mul(a, b), atol=1e-12)
    np.testing.assert_allclose(GT.quat_apply(ta, tv).numpy(), G.quat_apply(a, v), atol=1e-12)
    np.testing.assert_allclose(GT.quat_angle(ta, tb).numpy(), G.quat_angle(a, b), atol=1e-9)
    np.testing.assert_allclose(GT.quat_align_sign(ta, tb).numpy(), G.quat_align_sign(a, b))
    assert abs(float(GT.quat_chordal_sq(ta, -ta))) < 1e-12
    pa = np.concatenate([v, a])
    pb = np.concatenate([-v, b])
    np.testing.assert_allclose(GT.pose_compose(torch.tensor(pa), torch.tensor(pb)).numpy(),
                               G.pose_compose(pa, pb), atol=1e-12)
    np.testing.assert_allclose(GT.pose_inverse(torch.tensor(pa)).numpy(), G.pose_inverse(pa), atol=1e-12)
