"""Point features: interaction matrices checked against finite differences along a real motion.

The independent truth is the motion itself: a camera moving with the twist ξ for a time h has
moved by ``exp_se3(ξ h)`` (DESIGN §4), so a static point ``X`` (camera frame) is seen at
``inverse(exp_se3(ξ h)) X``. Re-projecting it and taking ``(s(h) − s(−h)) / 2h`` must give
``L ξ``.
"""

from __future__ import annotations

import math

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from omniservo.cameras.unified import UnifiedCamera
from omniservo.features.points import (
    ImagePoints,
    SpherePoints,
    image_points_interaction,
    sphere_points_interaction,
)
from omniservo.geometry import exp_se3, pose_to_matrix, transform_points
from tests.helpers import cameras
from tests.helpers import central_difference_along_motion as central_difference

H = 1e-5  # finite-difference step (s); truncation ~h², round-off ~eps/h, both ≪ 1e-6
REL = 1e-6

FAST = settings(max_examples=60, deadline=None)


# ----------------------------------------------------------------------------- strategies
def _floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def visible_points(draw: st.DrawFn, camera: UnifiedCamera, n_min: int = 1, n_max: int = 6) -> np.ndarray:
    """Camera-frame points ``(N, 3)`` well inside the camera's one-to-one region."""
    n = draw(st.integers(n_min, n_max))
    lo = camera.min_z_s + 0.2  # margin: the points stay valid along the small motion
    zs = draw(hnp.arrays(np.float64, n, elements=_floats(lo, 1.0)))
    phi = draw(hnp.arrays(np.float64, n, elements=_floats(0.0, 2.0 * math.pi)))
    rng_ = draw(hnp.arrays(np.float64, n, elements=_floats(0.3, 5.0)))
    sxy = np.sqrt(1.0 - zs * zs)
    d = np.stack([sxy * np.cos(phi), sxy * np.sin(phi), zs], -1)
    return rng_[:, None] * d


twists = hnp.arrays(np.float64, 6, elements=_floats(-1.0, 1.0)).filter(lambda w: np.linalg.norm(w) > 0.1)
poses = hnp.arrays(np.float64, 6, elements=_floats(-2.0, 2.0))


@st.composite
def scenes(draw: st.DrawFn, xi: float | None = None, n_min: int = 1) -> tuple:
    cam = draw(cameras(xi))
    X = draw(visible_points(cam, n_min=n_min))
    return cam, X, draw(twists)


# ----------------------------------------------------------------------------- helpers
def assert_matches_motion(fd: np.ndarray, L: np.ndarray, twist: np.ndarray) -> None:
    Lxi = L @ twist
    # Guard against twists nearly in L's null space (e.g. one point, 4-dim null space), where
    # a relative error is meaningless; any wrong entry of L still shows for generic twists.
    assume(np.linalg.norm(Lxi) > 1e-2 * np.linalg.norm(L) * np.linalg.norm(twist))
    rel = np.linalg.norm(fd - Lxi) / np.linalg.norm(Lxi)
    assert rel < REL, f"relative error {rel:.3e}"


def classical_L(X: np.ndarray) -> np.ndarray:
    """Chaumette–Hutchinson's closed form, from the 3D points (not from m, ρ)."""
    x, y, Z = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2], X[:, 2]
    o = np.zeros_like(x)
    Lx = np.stack([-1 / Z, o, x / Z, x * y, -(1 + x * x), y], -1)
    Ly = np.stack([o, -1 / Z, y / Z, 1 + y * y, -x * y, -x], -1)
    return np.stack([Lx, Ly], 1).reshape(-1, 6)


# ----------------------------------------------------------------------------- image points
@FAST
@given(scenes())
def test_image_points_interaction_matches_motion(scene) -> None:
    cam, X, twist = scene
    m = cam.project_normalized(X)
    assert np.isfinite(m).all()  # inside the model's one-to-one region (unbounded image)
    L = image_points_interaction(cam, m, np.linalg.norm(X, axis=-1))
    assert L.shape == (2 * len(X), 6)
    fd = central_difference(lambda Y: cam.project_normalized(Y).reshape(-1), X, twist)
    assert_matches_motion(fd, L, twist)


@FAST
@given(scenes(xi=0.0))
def test_image_points_perspective_matches_motion_and_closed_form(scene) -> None:
    cam, X, twist = scene
    m = cam.project_normalized(X)
    L = image_points_interaction(cam, m, np.linalg.norm(X, axis=-1))
    np.testing.assert_allclose(L, classical_L(X), rtol=1e-12, atol=1e-12)
    fd = central_difference(lambda Y: cam.project_normalized(Y).reshape(-1), X, twist)
    assert_matches_motion(fd, L, twist)


@FAST
@given(scenes(xi=0.0))
def test_image_points_tiny_xi_agrees_with_perspective_branch(scene) -> None:
    """ξ → 0 through the general (Jacobian) path tends to the closed form used at ξ = 0."""
    cam0, X, _ = scene
    cam = UnifiedCamera(cam0.fx, cam0.fy, cam0.cx, cam0.cy, xi=1e-10, skew=cam0.skew)
    rho = np.linalg.norm(X, axis=-1)
    L = image_points_interaction(cam, cam.project_normalized(X), rho)
    np.testing.assert_allclose(L, classical_L(X), rtol=1e-7, atol=1e-7)


def test_image_points_perspective_hand_worked() -> None:
    # X = (1, 2, 4): x = 0.25, y = 0.5, Z = 4, ρ = √21.
    cam = UnifiedCamera.perspective(800.0, 800.0, 320.0, 240.0)
    L = image_points_interaction(cam, [[0.25, 0.5]], [math.sqrt(21.0)])
    expected = [
        [-0.25, 0.0, 0.0625, 0.125, -1.0625, 0.5],
        [0.0, -0.25, 0.125, 1.25, -0.125, -0.25],
    ]
    np.testing.assert_allclose(L, expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize("xi", [0.0, 0.5, 1.0, 2.5])
def test_image_points_on_axis_hand_worked(xi: float) -> None:
    # X = (0, 0, Z): m = 0, dm/dX = diag(1, 1, 0)/(Z(1 + ξ)) ⇒
    # L = [[−k, 0, 0, 0, −Z k, 0], [0, −k, 0, Z k, 0, 0]] with k = 1/(Z(1 + ξ)).
    Z = 2.0
    cam = UnifiedCamera(500.0, 500.0, 0.0, 0.0, xi=xi)
    k = 1.0 / (Z * (1.0 + xi))
    L = image_points_interaction(cam, [[0.0, 0.0]], [Z])
    expected = [[-k, 0, 0, 0, -Z * k, 0], [0, -k, 0, Z * k, 0, 0]]
    np.testing.assert_allclose(L, expected, rtol=0, atol=1e-15)


def test_image_points_parabolic_hand_worked() -> None:
    # ξ = 1, X = (1, 0, 0): ρ = 1, m = (1, 0); d(Z + ρ)/dX = (1, 0, 1) ⇒ dm_x/dX = (0, 0, −1),
    # dm_y/dX = (0, 1, 0); with [X]× = [[0,0,0],[0,0,−1],[0,1,0]]:
    cam = UnifiedCamera(400.0, 400.0, 320.0, 240.0, xi=1.0)
    X = np.array([[1.0, 0.0, 0.0]])
    np.testing.assert_allclose(cam.project_normalized(X), [[1.0, 0.0]], atol=1e-15)
    L = image_points_interaction(cam, [[1.0, 0.0]], [1.0])
    expected = [[0, 0, 1, 0, -1, 0], [0, -1, 0, 0, 0, -1]]
    np.testing.assert_allclose(L, expected, rtol=0, atol=1e-14)


@settings(max_examples=20, deadline=None)
@given(cameras(), st.integers(1, 4), st.integers(0, 2**32 - 1))
def test_image_points_interaction_batches(cam, B, seed) -> None:
    """Leading batch dims give, entry by entry, the unbatched result."""
    rng = np.random.default_rng(seed)
    zs = rng.uniform(cam.min_z_s + 0.2, 1.0, (B, 5))
    phi = rng.uniform(0, 2 * np.pi, (B, 5))
    X = rng.uniform(0.3, 5, (B, 5, 1)) * np.stack(
        [np.sqrt(1 - zs**2) * np.cos(phi), np.sqrt(1 - zs**2) * np.sin(phi), zs], -1
    )
    m, rho = cam.project_normalized(X), np.linalg.norm(X, axis=-1)
    L = image_points_interaction(cam, m, rho)
    assert L.shape == (B, 10, 6)
    for b in range(B):
        np.testing.assert_array_equal(L[b], image_points_interaction(cam, m[b], rho[b]))


# ----------------------------------------------------------------------------- sphere points
def _unit(Y: np.ndarray) -> np.ndarray:
    return (Y / np.linalg.norm(Y, axis=-1, keepdims=True)).reshape(-1)


@FAST
@given(scenes())
def test_sphere_points_interaction_matches_motion(scene) -> None:
    _, X, twist = scene
    rho = np.linalg.norm(X, axis=-1)
    L = sphere_points_interaction(X / rho[:, None], rho)
    assert L.shape == (3 * len(X), 6)
    fd = central_difference(_unit, X, twist)
    assert_matches_motion(fd, L, twist)


def test_sphere_points_hand_worked() -> None:
    # s = (0, 0, 1), ρ = 2: (s sᵀ − I)/ρ = diag(−½, −½, 0), [s]× = [[0,−1,0],[1,0,0],[0,0,0]].
    L = sphere_points_interaction([[0.0, 0.0, 1.0]], [2.0])
    expected = [[-0.5, 0, 0, 0, -1, 0], [0, -0.5, 0, 1, 0, 0], [0, 0, 0, 0, 0, 0]]
    np.testing.assert_allclose(L, expected, rtol=0, atol=1e-15)


# ----------------------------------------------------------------------------- feature classes
@st.composite
def observed_scenes(draw: st.DrawFn) -> tuple:
    cam = draw(cameras())
    X = draw(visible_points(cam, n_min=3, n_max=6))
    wMc = pose_to_matrix(draw(poses))
    return cam, X, wMc, transform_points(wMc, X), draw(twists)


def _observe_moved(cam, wMc, points_w, twist, h):
    return cam.observe((wMc @ exp_se3(twist * h))[None], points_w)


@FAST
@given(observed_scenes())
def test_image_points_feature_on_observation(scene) -> None:
    cam, X, wMc, points_w, twist = scene
    feat = ImagePoints(cam)
    obs = cam.observe(wMc[None], points_w)
    assert np.isfinite(obs.m).all() and np.isfinite(obs.rays).all()
    s = feat.value(obs)
    assert s.shape == (1, 2 * len(X))
    np.testing.assert_allclose(s[0], cam.project_normalized(X).reshape(-1), rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(obs.rho[0], np.linalg.norm(X, axis=-1), rtol=1e-12)
    L = feat.interaction(obs, obs.rho)
    assert L.shape == (1, 2 * len(X), 6)
    h = H  # the pixels' round trip through K adds ~1e-14 to s: still ≪ 1e-6 · 2h ‖Lξ‖
    fd = (
        feat.value(_observe_moved(cam, wMc, points_w, twist, h))[0]
        - feat.value(_observe_moved(cam, wMc, points_w, twist, -h))[0]
    ) / (2 * h)
    assert_matches_motion(fd, L[0], twist)


@FAST
@given(observed_scenes())
def test_sphere_points_feature_on_observation(scene) -> None:
    cam, X, wMc, points_w, twist = scene
    feat = SpherePoints()
    obs = cam.observe(wMc[None], points_w)
    s = feat.value(obs)
    assert s.shape == (1, 3 * len(X))
    np.testing.assert_allclose(s[0], _unit(X), rtol=1e-9, atol=1e-10)
    L = feat.interaction(obs, obs.rho)
    assert L.shape == (1, 3 * len(X), 6)
    h = H
    fd = (
        feat.value(_observe_moved(cam, wMc, points_w, twist, h))[0]
        - feat.value(_observe_moved(cam, wMc, points_w, twist, -h))[0]
    ) / (2 * h)
    assert_matches_motion(fd, L[0], twist)


@settings(max_examples=20, deadline=None)
@given(cameras(), st.integers(0, 2**32 - 1))
def test_features_on_a_batch_of_poses(cam, seed) -> None:
    """A batch of B poses gives, row by row, the single-pose results."""
    rng = np.random.default_rng(seed)
    B = 4
    X = rng.uniform(0.5, 3.0) * np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.0, 0.1, 1.0], [0.1, 0.1, 1.0]])
    wMc = pose_to_matrix(rng.uniform(-0.05, 0.05, (B, 6)))
    points_w = X  # world = camera frame of the identity pose; the small poses keep them visible
    obs = cam.observe(wMc, points_w)
    assert np.isfinite(obs.m).all() and np.isfinite(obs.rays).all()
    for feat, k in ((ImagePoints(cam), 2), (SpherePoints(), 3)):
        s, L = feat.value(obs), feat.interaction(obs, obs.rho)
        assert s.shape == (B, k * 4) and L.shape == (B, k * 4, 6)
        for b in range(B):
            one = cam.observe(wMc[b : b + 1], points_w)
            np.testing.assert_allclose(s[b], feat.value(one)[0], rtol=1e-14, atol=1e-15)
            np.testing.assert_allclose(L[b], feat.interaction(one, one.rho)[0], rtol=1e-14, atol=1e-15)
