"""Tests of omniservo.geometry against independent references.

References: ``scipy.linalg.expm`` of the skew / twist matrices, ``np.cross``, ``np.linalg.inv``,
explicit homogeneous products, and the physical definition of a twist transform (the velocity
of a frame rigidly attached to a moving frame, by central differences).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from omniservo.geometry import (
    compose,
    exp_se3,
    exp_so3,
    inverse,
    log_se3,
    log_so3,
    matrix_to_pose,
    pose_to_matrix,
    rotation_angle,
    skew,
    transform_points,
    twist_transform,
    vex,
)

SETTINGS = settings(max_examples=40, deadline=None)

# ----------------------------------------------------------------------------- strategies
finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)


@st.composite
def unit_vectors(draw):
    # Uniform-ish on the sphere from (z, azimuth); never degenerate.
    z = draw(st.floats(-1.0, 1.0))
    phi = draw(st.floats(0.0, 2.0 * math.pi))
    s = math.sqrt(max(0.0, 1.0 - z * z))
    return np.array([s * math.cos(phi), s * math.sin(phi), z])


# Angles: 0 exactly, tiny, log-uniform small, generic, and close to π.
angles = st.one_of(
    st.just(0.0),
    st.sampled_from([1e-12, 1e-8, 1e-6, 1e-4, math.pi - 1e-6, math.pi - 1e-9]),
    st.floats(-12.0, math.log10(math.pi)).map(lambda e: 10.0**e).filter(lambda t: t < math.pi - 1e-9),
    st.floats(0.0, math.pi - 1e-9),
    st.floats(-9.0, 0.0).map(lambda e: math.pi - 10.0**e),  # approaching π
)


@st.composite
def rotation_vectors(draw, max_angle=math.pi - 1e-9):
    theta = min(draw(angles), max_angle)
    return theta * draw(unit_vectors())


@st.composite
def poses(draw):
    return np.concatenate([draw(vec3), draw(rotation_vectors())])


def hat_twist(xi):
    """4×4 matrix [[ω]×, v; 0, 0] of the twist [v, ω] — built by hand, not with skew()."""
    v, w = xi[:3], xi[3:]
    M = np.zeros((4, 4))
    M[:3, :3] = [[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]]
    M[:3, 3] = v
    return M


def random_rigid(rng):
    w = rng.normal(size=3)
    w *= rng.uniform(0.0, math.pi) / np.linalg.norm(w)
    T = np.eye(4)
    T[:3, :3] = expm(hat_twist(np.r_[0.0, 0.0, 0.0, w])[:3, :3])
    T[:3, 3] = rng.normal(size=3) * 2.0
    return T


# ----------------------------------------------------------------------------- skew / vex
@SETTINGS
@given(vec3, vec3)
def test_skew_is_cross_product_and_vex_inverts_it(v, w):
    S = skew(v)
    np.testing.assert_allclose(S @ w, np.cross(v, w), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(S, -S.T)
    np.testing.assert_array_equal(vex(S), v)


@SETTINGS
@given(vec3, st.tuples(*[finite] * 6))
def test_vex_ignores_symmetric_part(v, sym):
    a, b, c, d, e, f = sym
    Sym = np.array([[a, b, c], [b, d, e], [c, e, f]])
    np.testing.assert_allclose(vex(skew(v) + Sym), v, rtol=0, atol=1e-14)


# ----------------------------------------------------------------------------- SO(3)
@SETTINGS
@given(st.floats(0.0, 3.0 * math.pi), unit_vectors())
def test_exp_so3_matches_expm(theta, u):
    w = theta * u
    R = exp_so3(w)
    # scipy's scaling-and-squaring is itself good to ~1e-13 here
    np.testing.assert_allclose(R, expm(hat_twist(np.r_[0, 0, 0, w])[:3, :3]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), rtol=0, atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)


@SETTINGS
@given(rotation_vectors())
def test_log_so3_inverts_exp_so3(w):
    with np.errstate(divide="raise", invalid="raise", over="raise"):
        R = exp_so3(w)
        w_back = log_so3(R)
    assert np.all(np.isfinite(w_back))
    np.testing.assert_allclose(w_back, w, rtol=0, atol=1e-12)
    assert rotation_angle(R) == pytest.approx(np.linalg.norm(w), abs=1e-12)


@pytest.mark.parametrize(
    "theta",
    [0.0, 1e-12, 1e-8, 1e-4, 2.0, math.acos(-0.99), math.pi - 1e-3, math.pi - 1e-4, math.pi - 1e-5]
    + [math.pi - 1e-6, math.pi - 1e-9, math.pi - 1e-12],
)
def test_log_so3_special_angles(theta):
    rng = np.random.default_rng(1)
    for _ in range(50):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        w = theta * u
        with np.errstate(divide="raise", invalid="raise", over="raise"):
            w_back = log_so3(exp_so3(w))
        assert np.all(np.isfinite(w_back))
        np.testing.assert_allclose(w_back, w, rtol=0, atol=1e-12)


def test_log_so3_identity_is_exactly_zero():
    with np.errstate(divide="raise", invalid="raise", over="raise"):
        np.testing.assert_array_equal(log_so3(np.eye(3)), np.zeros(3))
        np.testing.assert_array_equal(exp_so3(np.zeros(3)), np.eye(3))


def _exact_half_turns():
    # Rotations by exactly π: R = 2uuᵀ − I, exactly representable for these axes.
    yield np.diag([1.0, -1.0, -1.0])
    yield np.diag([-1.0, 1.0, -1.0])
    yield np.diag([-1.0, -1.0, 1.0])
    yield np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # u = (1, 1, 0)/√2
    yield np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])  # u = (0, 1, 1)/√2
    rng = np.random.default_rng(7)
    for _ in range(20):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        yield 2.0 * np.outer(u, u) - np.eye(3)


@pytest.mark.parametrize("R", list(_exact_half_turns()))
def test_log_so3_at_exactly_pi(R):
    # The sign of the axis is ambiguous at θ = π: check the angle and exp(log R) = R.
    with np.errstate(divide="raise", invalid="raise", over="raise"):
        w = log_so3(R)
    assert np.all(np.isfinite(w))
    assert np.linalg.norm(w) == pytest.approx(math.pi, abs=1e-12)
    np.testing.assert_allclose(exp_so3(w), R, rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------- SE(3)
@st.composite
def twists(draw, max_angle=math.pi - 1e-9):
    return np.concatenate([draw(vec3), draw(rotation_vectors(max_angle))])


@SETTINGS
@given(twists())
def test_exp_se3_matches_expm(xi):
    with np.errstate(divide="raise", invalid="raise", over="raise"):
        T = exp_se3(xi)
    ref = expm(hat_twist(xi))
    scale = 1.0 + np.linalg.norm(xi[:3])
    np.testing.assert_allclose(T, ref, rtol=0, atol=1e-12 * scale)
    np.testing.assert_array_equal(T[3], [0.0, 0.0, 0.0, 1.0])


@SETTINGS
@given(twists())
def test_log_se3_inverts_exp_se3(xi):
    with np.errstate(divide="raise", invalid="raise", over="raise"):
        back = log_se3(expm(hat_twist(xi)))
    assert np.all(np.isfinite(back))
    scale = 1.0 + np.linalg.norm(xi[:3])
    np.testing.assert_allclose(back, xi, rtol=0, atol=1e-12 * scale)


@pytest.mark.parametrize("theta", [1.0001e-4, 1.5e-4, 3e-4, 1e-3, 0.0999, 0.1001, 0.3])
def test_log_se3_accurate_around_the_series_switch(theta):
    # Deterministic (no hypothesis shrinking on an expected failure).
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(20):
        u = rng.normal(size=3)
        v = rng.normal(size=3)
        xi = np.concatenate([v, theta * u / np.linalg.norm(u)])
        back = log_se3(expm(hat_twist(xi)))
        worst = max(worst, np.abs(back - xi).max() / (1.0 + np.linalg.norm(v)))
    assert worst < 1e-12


@SETTINGS
@given(poses())
def test_exp_of_log_se3_is_identity_on_matrices(pose):
    T = pose_to_matrix(pose)
    np.testing.assert_allclose(exp_se3(log_se3(T)), T, rtol=0, atol=1e-11 * (1 + np.abs(pose[:3]).max()))


@SETTINGS
@given(poses())
def test_pose_matrix_round_trip(pose):
    T = pose_to_matrix(pose)
    # independent construction: rotation from expm, translation as given
    np.testing.assert_allclose(T[:3, :3], expm(hat_twist(np.r_[0, 0, 0, pose[3:]])[:3, :3]), atol=1e-13)
    np.testing.assert_array_equal(T[:3, 3], pose[:3])
    np.testing.assert_array_equal(T[3], [0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(matrix_to_pose(T), pose, rtol=0, atol=1e-12)


@SETTINGS
@given(poses(), poses())
def test_inverse_and_compose(p1, p2):
    A, B = pose_to_matrix(p1), pose_to_matrix(p2)
    np.testing.assert_allclose(inverse(A), np.linalg.inv(A), rtol=0, atol=1e-12)
    np.testing.assert_allclose(compose(A, inverse(A)), np.eye(4), rtol=0, atol=1e-13 * (1 + np.abs(p1).max()))
    np.testing.assert_allclose(compose(inverse(A), A), np.eye(4), rtol=0, atol=1e-13 * (1 + np.abs(p1).max()))
    np.testing.assert_allclose(compose(A, B), A @ B, rtol=0, atol=1e-14 * (1 + np.abs(p1).max()))
    # (AB)⁻¹ = B⁻¹A⁻¹
    np.testing.assert_allclose(inverse(compose(A, B)), inverse(B) @ inverse(A), rtol=0, atol=1e-11)


@SETTINGS
@given(poses(), st.integers(1, 7), st.integers(0, 2**32 - 1))
def test_transform_points_is_homogeneous_product(pose, n, seed):
    T = pose_to_matrix(pose)
    X = np.random.default_rng(seed).normal(size=(n, 3)) * 3.0
    Xh = np.c_[X, np.ones(n)]
    ref = np.array([T @ x for x in Xh])[:, :3]
    np.testing.assert_allclose(transform_points(T, X), ref, rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------- twist transform
@SETTINGS
@given(poses(), twists())
def test_twist_transform_adjoint_identity(pose, xi):
    # exp(Ad_T ξ) = T exp(ξ) T⁻¹, with everything on the right from scipy.
    T = pose_to_matrix(pose)
    lhs = expm(hat_twist(twist_transform(T) @ xi))
    rhs = T @ expm(hat_twist(xi)) @ np.linalg.inv(T)
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-9 * (1 + np.abs(pose).max()) ** 2)


@SETTINGS
@given(poses(), poses(), vec3, vec3)
def test_twist_transform_rigidly_attached_frame(pose_wa, pose_ab, v_a, w_a):
    """Frame b rigidly attached to a: wMb(t) = wMa exp(t ξ_a) aMb. The twist of b in b is bVa ξ_a."""
    wMa, aMb = pose_to_matrix(pose_wa), pose_to_matrix(pose_ab)
    xi_a = np.r_[v_a, w_a]
    h = 1e-6

    def wMb(t):
        return wMa @ expm(hat_twist(t * xi_a)) @ aMb

    dT = (wMb(h) - wMb(-h)) / (2.0 * h)
    body = np.linalg.inv(wMb(0.0)) @ dT  # [[ω_b]×, v_b; 0, 0]
    w_b = np.array([body[2, 1], body[0, 2], body[1, 0]])
    v_b = body[:3, 3]
    predicted = twist_transform(np.linalg.inv(aMb)) @ xi_a  # bVa ξ_a
    scale = 1.0 + np.linalg.norm(xi_a) * (1.0 + np.linalg.norm(pose_ab[:3]))
    np.testing.assert_allclose(predicted, np.r_[v_b, w_b], rtol=0, atol=1e-6 * scale)


# ----------------------------------------------------------------------------- batching
def test_batch_shapes_match_loops():
    rng = np.random.default_rng(3)
    shape = (2, 3)
    xi = rng.normal(size=shape + (6,))
    xi[0, 0, 3:] = 0.0  # θ = 0 inside a batch
    xi[0, 1, 3:] *= 1e-9  # tiny
    xi[1, 2, 3:] *= (math.pi - 1e-7) / np.linalg.norm(xi[1, 2, 3:])  # near π
    T = exp_se3(xi)
    R = exp_so3(xi[..., 3:])
    P = pose_to_matrix(xi)
    X = rng.normal(size=shape + (5, 3))
    assert T.shape == shape + (4, 4)
    assert R.shape == shape + (3, 3)
    assert log_se3(T).shape == shape + (6,)
    assert log_so3(R).shape == shape + (3,)
    assert skew(xi[..., :3]).shape == shape + (3, 3)
    assert vex(skew(xi[..., :3])).shape == shape + (3,)
    assert twist_transform(T).shape == shape + (6, 6)
    assert transform_points(T, X).shape == shape + (5, 3)
    assert rotation_angle(R).shape == shape
    for i in range(shape[0]):
        for j in range(shape[1]):
            np.testing.assert_array_equal(T[i, j], exp_se3(xi[i, j]))
            np.testing.assert_array_equal(R[i, j], exp_so3(xi[i, j, 3:]))
            np.testing.assert_array_equal(P[i, j], pose_to_matrix(xi[i, j]))
            np.testing.assert_array_equal(log_se3(T)[i, j], log_se3(T[i, j]))
            np.testing.assert_array_equal(log_so3(R)[i, j], log_so3(R[i, j]))
            np.testing.assert_array_equal(matrix_to_pose(P)[i, j], matrix_to_pose(P[i, j]))
            np.testing.assert_array_equal(inverse(T)[i, j], inverse(T[i, j]))
            np.testing.assert_array_equal(twist_transform(T)[i, j], twist_transform(T[i, j]))
            np.testing.assert_allclose(transform_points(T, X)[i, j], transform_points(T[i, j], X[i, j]))
            np.testing.assert_array_equal(skew(xi[..., :3])[i, j], skew(xi[i, j, :3]))
            np.testing.assert_array_equal(rotation_angle(R)[i, j], rotation_angle(R[i, j]))


def test_compose_and_transform_broadcast():
    rng = np.random.default_rng(4)
    A = np.stack([random_rigid(rng) for _ in range(3)])  # (3, 4, 4)
    B = random_rigid(rng)  # (4, 4)
    C = compose(A, B)
    assert C.shape == (3, 4, 4)
    for i in range(3):
        np.testing.assert_allclose(C[i], A[i] @ B, rtol=0, atol=1e-14)
    X = rng.normal(size=(4, 3))  # same points seen from three frames
    Y = transform_points(A, X)
    assert Y.shape == (3, 4, 3)
    for i in range(3):
        np.testing.assert_allclose(Y[i], (A[i] @ np.c_[X, np.ones(4)].T).T[:, :3], atol=1e-12)
