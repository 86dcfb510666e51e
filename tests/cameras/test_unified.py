"""Tests of the unified central camera model (Mei convention, Tahri eq. 1–2, 46–49).

Independent truths: the projection formula written out here point by point, the unit sphere
(lift ∘ project = X/‖X‖), the geometry of the model's one-to-one region (z_s > −min(ξ, 1/ξ)),
central finite differences for every Jacobian and per-point loops for broadcasting.
"""

from __future__ import annotations

import math
from functools import partial

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.cameras.unified import UnifiedCamera
from tests import helpers
from tests.helpers import central_difference

SETTINGS = settings(max_examples=40, deadline=None)


# ----------------------------------------------------------------------------- references
def ref_project(cam_params, X):
    """Pixels of one point X by Tahri eq. (1) and p = K m, written out by hand."""
    fx, fy, cx, cy, xi, s = cam_params
    x, y, z = X
    den = z + xi * math.sqrt(x * x + y * y + z * z)
    mx, my = x / den, y / den
    return np.array([fx * mx + s * my + cx, fy * my + cy])


def sphere_z(X):
    return X[..., 2] / np.linalg.norm(X, axis=-1)


def model_lower_bound(xi):
    """The one-to-one region is z_s > this (derived here, not read from the camera)."""
    return 0.0 if xi == 0.0 else -min(xi, 1.0 / xi)


# ----------------------------------------------------------------------------- strategies
# ξ ≥ 1e-9 or exactly 0: below ~1e-300, X/(Z + ξ‖X‖) overflows at Z = 0 (a degenerate case).
xis = st.one_of(st.sampled_from([0.0, 1.0, 0.5, 2.0, 3.0]), st.floats(1e-9, 3.0))


cameras = partial(helpers.cameras, xi=xis, cx=(0.0, 1000.0), cy=(0.0, 1000.0))


def params(cam):
    return (cam.fx, cam.fy, cam.cx, cam.cy, cam.xi, cam.skew)


def points_on_directions(z_s, phi, rho):
    z_s, phi, rho = map(np.asarray, (z_s, phi, rho))
    r = np.sqrt(np.maximum(0.0, 1.0 - z_s * z_s))
    return rho[..., None] * np.stack([r * np.cos(phi), r * np.sin(phi), z_s], -1)


@st.composite
def point_clouds(draw, n=24, z_min=-1.0, z_max=1.0):
    """n points in all directions (z_s uniform in [z_min, z_max]) at distances 1e-2 … 1e2 m."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    z_s = rng.uniform(z_min, z_max, n)
    z_s[: min(n, 3)] = [z_min, z_max, 0.0][: min(n, 3)]
    phi = rng.uniform(0.0, 2.0 * math.pi, n)
    rho = 10.0 ** rng.uniform(-2.0, 2.0, n)
    return points_on_directions(z_s, phi, rho)


# ----------------------------------------------------------------------------- projection
@SETTINGS
@given(cameras(), point_clouds())
def test_project_matches_formula_where_visible(cam, X):
    uv = cam.project(X)
    vis = cam.visible(X)
    for k in np.flatnonzero(vis):
        np.testing.assert_allclose(uv[k], ref_project(params(cam), X[k]), rtol=1e-13, atol=1e-9)
    # outside the model's region the projection is NaN (documented), not a silent value
    outside = ~(sphere_z(X) > model_lower_bound(cam.xi))
    assert np.all(np.isnan(uv[outside]))
    # unbounded camera: inside the region every point is visible (finite pixels)
    assert np.all(vis[~outside])


@SETTINGS
@given(cameras(), point_clouds(n=64))
def test_lift_inverts_project_on_the_visible_region(cam, X):
    vis = cam.visible(X)
    z_s = sphere_z(X)
    # the mask is not vacuous: everything comfortably inside the region is visible
    assert np.all(vis[z_s > model_lower_bound(cam.xi) + 1e-9])
    Xs = cam.lift(cam.project(X[vis]))
    truth = X[vis] / np.linalg.norm(X[vis], axis=-1, keepdims=True)
    # Lifting is ill-conditioned only at a fisheye's fold (z_s → −1/ξ), where the square root
    # √(1 + (1 − ξ²) r²) = (1 + ξ z_s)/(z_s + ξ) vanishes: allow eps/root there.
    zs = truth[:, 2]
    root = (1.0 + cam.xi * zs) / (zs + cam.xi) if cam.xi > 0 else np.ones_like(zs)
    tol = 1e-12 + 1e-14 / np.abs(root)
    err = np.linalg.norm(Xs - truth, axis=-1)
    assert np.all(err <= tol), (err / tol).max()


# ----------------------------------------------------------------------------- visibility
@SETTINGS
@given(cameras(), point_clouds(n=64))
def test_mask_is_exactly_the_one_to_one_region(cam, X):
    z_s = sphere_z(X)
    expected = z_s > model_lower_bound(cam.xi)
    if cam.xi == 0.0:
        expected = X[:, 2] > 0.0
    np.testing.assert_array_equal(cam.visible(X), expected)


@pytest.mark.parametrize(
    ("xi", "X", "visible"),
    [
        # (3, 0, −4)/5: z_s = −0.8 exactly in float; ξ = 0.8 and ξ = 1/0.8 put it on the boundary.
        (0.8, (3.0, 0.0, -4.0), False),
        (1.25, (3.0, 0.0, -4.0), False),
        (0.8000001, (3.0, 0.0, -4.0), True),
        (1.2499999, (3.0, 0.0, -4.0), True),
        (0.0, (1.0, 2.0, 0.0), False),  # Z = 0 for a pinhole
        (0.0, (1.0, 2.0, 1e-300), True),
        (0.0, (0.0, 0.0, -1.0), False),
        (1.0, (0.0, 0.0, -1.0), False),  # the parabola's blind direction
        (1.0, (1e-4, 0.0, -1.0), True),
        (0.5, (0.0, 0.0, 0.0), False),  # the centre itself
        (2.0, (0.0, 0.0, 0.0), False),
    ],
)
def test_mask_boundary(xi, X, visible):
    cam = UnifiedCamera(300.0, 300.0, 320.0, 240.0, xi=xi)
    assert bool(cam.visible(np.array([X]))[0]) is visible


@SETTINGS
@given(cameras(xi=st.floats(1.0 + 1e-3, 3.0)), st.integers(0, 2**32 - 1))
def test_fisheye_fold_is_masked_and_image_circle(cam, seed):
    rng = np.random.default_rng(seed)
    xi = cam.xi
    # Beyond the fold: −1 < z_s < −1/ξ. The formula still gives finite pixels (den > 0) …
    z_s = rng.uniform(-1.0 + 1e-6, -1.0 / xi - 1e-9, 32)
    X = points_on_directions(z_s, rng.uniform(0, 2 * math.pi, 32), np.ones(32))
    assert not cam.visible(X).any()
    folded_px = np.array([ref_project(params(cam), x) for x in X])
    assert np.all(np.isfinite(folded_px))
    # … inside the image circle, where they would lift to a different ray: that is why they are masked.
    r_max = 1.0 / math.sqrt(xi * xi - 1.0)
    assert cam.max_image_radius == pytest.approx(r_max, rel=1e-14)
    m = cam.normalize(folded_px)
    assert np.all(np.hypot(m[:, 0], m[:, 1]) <= r_max * (1 + 1e-12))
    # The fold itself (z_s = −1/ξ) maps onto the circle r = 1/√(ξ² − 1).
    z = -1.0 / xi
    assert math.sqrt(1.0 - z * z) / (z + xi) == pytest.approx(r_max, rel=1e-12)
    # liftable ⇔ inside the circle; outside, lift has no preimage (NaN)
    radii = r_max * np.array([0.0, 0.5, 0.999, 1.001, 1.5, 10.0])
    ang = rng.uniform(0, 2 * math.pi, radii.size)
    uv = cam.to_pixels(np.stack([radii * np.cos(ang), radii * np.sin(ang)], -1))
    np.testing.assert_array_equal(cam.liftable(uv), radii < r_max)
    Xs = cam.lift(uv)
    inside = radii < r_max
    assert np.all(np.isfinite(Xs[inside]))
    np.testing.assert_allclose(np.linalg.norm(Xs[inside], axis=-1), 1.0, atol=1e-12)
    assert np.all(Xs[inside][:, 2] >= -1.0 / xi - 1e-9)  # lifted rays stay on the near side of the fold
    assert np.all(np.isnan(Xs[~inside]))


@SETTINGS
@given(
    cameras(),
    point_clouds(n=64),
    st.integers(1, 2000),
    st.integers(1, 2000),
)
def test_image_bounds(cam, X, width, height):
    bounded = UnifiedCamera(*params(cam)[:4], xi=cam.xi, skew=cam.skew, width=width, height=height)
    z_s = sphere_z(X)
    vis = bounded.visible(X)
    for k in range(len(X)):
        if not z_s[k] > model_lower_bound(cam.xi):
            assert not vis[k]
            continue
        u, v = ref_project(params(cam), X[k])
        margin = 1e-9 * (1.0 + abs(u) + abs(v))
        if min(abs(u), abs(u - width), abs(v), abs(v - height)) < margin:
            continue  # on an edge to round-off
        assert vis[k] == (0.0 <= u < width and 0.0 <= v < height)


@SETTINGS
@given(cameras(), st.integers(1, 2000), st.integers(1, 2000))
def test_image_bounds_at_the_edges(cam, width, height):
    """Rays lifted from pixels just inside / outside each edge (1e-6 px away)."""
    bounded = UnifiedCamera(*params(cam)[:4], xi=cam.xi, skew=cam.skew, width=width, height=height)
    e = 1e-6
    us = [-e, e, width / 2, width - e, width + e]
    vs = [-e, e, height / 2, height - e, height + e]
    uv = np.array([(u, v) for u in us for v in vs])
    # keep the pixels the model can lift (a fisheye's image circle may not cover the corners)
    uv = uv[cam.liftable(uv)]
    X = cam.lift(uv) * 3.0
    expected = (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
    np.testing.assert_array_equal(bounded.visible(X), expected)


@pytest.mark.parametrize(
    ("X", "visible"),
    [
        ((0.0, 1.0, 1.0), True),  # u = 0 exactly: inside ([0, width))
        ((-1e-9, 1.0, 1.0), False),
        ((3.0, 1.0, 1.0), False),  # u = width = 300 exactly: outside
        ((2.999999, 1.0, 1.0), True),
        ((1.0, 0.0, 1.0), True),  # v = 0 exactly
        ((1.0, 2.0, 1.0), False),  # v = height = 200 exactly
        ((1.0, 1.999999, 1.0), True),
    ],
)
def test_image_bounds_exact_edges(X, visible):
    cam = UnifiedCamera.perspective(100.0, 100.0, 0.0, 0.0, width=300, height=200)
    assert bool(cam.visible(np.array([X]))[0]) is visible


@pytest.mark.parametrize("xi", [0.0, 0.7, 1.0, 2.5])
@pytest.mark.parametrize("max_angle", [30.0, 60.0, 89.0, 95.0, 120.0])
def test_max_angle_deg_edges(xi, max_angle):
    cam = UnifiedCamera(300.0, 300.0, 320.0, 240.0, xi=xi, max_angle_deg=max_angle)
    lower = model_lower_bound(xi)
    for delta, inside in ((-1e-6, True), (1e-6, False)):
        a = math.radians(max_angle + delta)
        X = np.array([[math.sin(a), 0.0, math.cos(a)]])
        expected = inside and math.cos(a) > lower
        assert bool(cam.visible(X)[0]) is expected


@SETTINGS
@given(cameras(), point_clouds(n=64), st.floats(1.0, 180.0))
def test_max_angle_deg(cam, X, max_angle):
    limited = UnifiedCamera(*params(cam)[:4], xi=cam.xi, skew=cam.skew, max_angle_deg=max_angle)
    angle = np.degrees(np.arctan2(np.hypot(X[:, 0], X[:, 1]), X[:, 2]))
    in_region = sphere_z(X) > model_lower_bound(cam.xi)
    clear = np.abs(angle - max_angle) > 1e-9
    vis = limited.visible(X)
    np.testing.assert_array_equal(vis[clear], (in_region & (angle <= max_angle))[clear])
    # pixels: liftable exactly where the ray is inside the cone (for rays of the model region).
    # A cone reaching past a fisheye's fold is a known bug, tested separately below.
    if cam.xi > 1.0 and math.cos(math.radians(max_angle)) < -1.0 / cam.xi:
        return
    ok = in_region & clear & (sphere_z(X) > model_lower_bound(cam.xi) + 1e-6)
    uv = np.array([ref_project(params(cam), x) for x in X[ok]]).reshape(-1, 2)
    np.testing.assert_array_equal(limited.liftable(uv), angle[ok] <= max_angle)


@pytest.mark.parametrize(("xi", "max_angle", "angle"), [(3.0, 150.0, 100.0), (1.5, 170.0, 120.0)])
def test_liftable_when_the_cone_reaches_past_the_fisheye_fold(xi, max_angle, angle):
    cam = UnifiedCamera(300.0, 300.0, 320.0, 240.0, xi=xi, max_angle_deg=max_angle)
    a = math.radians(angle)
    X = np.array([[math.sin(a), 0.0, math.cos(a)]])
    assert cam.visible(X)[0]
    assert cam.liftable(cam.project(X))[0]
    assert cam.max_image_radius == pytest.approx(1.0 / math.sqrt(xi * xi - 1.0))


# ----------------------------------------------------------------------------- Jacobians
def rel_err(A, B):
    return np.abs(A - B).max() / np.abs(B).max()


def interior_points(draw_seed, xi, n=8):
    """Points at least 0.1 inside the one-to-one region (in z_s), all directions, 0.1 … 10 m."""
    rng = np.random.default_rng(draw_seed)
    z_lo = model_lower_bound(xi) + 0.1
    z_s = rng.uniform(z_lo, 1.0, n)
    return points_on_directions(z_s, rng.uniform(0, 2 * math.pi, n), 10.0 ** rng.uniform(-1, 1, n))


@SETTINGS
@given(cameras(), st.integers(0, 2**32 - 1))
def test_jacobian_project_and_normalized_by_finite_differences(cam, seed):
    X = interior_points(seed, cam.xi)
    J = cam.jacobian_project(X)
    Jm = cam.jacobian_normalized(X)
    assert J.shape == (len(X), 2, 3)
    assert Jm.shape == (len(X), 2, 3)
    for k, x in enumerate(X):
        h = 1e-6 * np.linalg.norm(x)
        J_fd = central_difference(lambda y: ref_project(params(cam), y), x, h)
        assert rel_err(J[k], J_fd) < 1e-6
        Jm_fd = central_difference(lambda y: cam.project_normalized(y[None])[0], x, h)
        assert rel_err(Jm[k], Jm_fd) < 1e-6


@SETTINGS
@given(cameras(), st.integers(0, 2**32 - 1))
def test_jacobian_lift_and_lift_normalized_by_finite_differences(cam, seed):
    X = interior_points(seed, cam.xi)
    uv = cam.project(X)
    m = cam.project_normalized(X)
    J = cam.jacobian_lift(uv)
    Jm = cam.jacobian_lift_normalized(m)
    assert J.shape == (len(X), 3, 2)
    assert Jm.shape == (len(X), 3, 2)
    for k in range(len(X)):
        J_fd = central_difference(lambda p: cam.lift(p[None])[0], uv[k], 1e-4)
        assert rel_err(J[k], J_fd) < 1e-6
        hm = 1e-6 * (1.0 + np.linalg.norm(m[k]))
        Jm_fd = central_difference(lambda q: cam.lift_normalized(q[None])[0], m[k], hm)
        assert rel_err(Jm[k], Jm_fd) < 1e-6
        # the lifted ray is a unit vector, so dXs is orthogonal to Xs (Tahri eq. 47)
        Xs = cam.lift(uv[k][None])[0]
        assert np.abs(Xs @ J[k]).max() < 1e-9 * np.abs(J[k]).max()


# ----------------------------------------------------------------------------- broadcasting
@SETTINGS
@given(cameras(), st.integers(0, 2**32 - 1))
def test_broadcasting_matches_per_point_loops(cam, seed):
    rng = np.random.default_rng(seed)
    B, N = 3, 5
    z_s = rng.uniform(-1.0, 1.0, (B, N))
    X = points_on_directions(z_s, rng.uniform(0, 2 * math.pi, (B, N)), 10.0 ** rng.uniform(-1, 1, (B, N)))
    uv = cam.project(X)
    vis = cam.visible(X)
    assert uv.shape == (B, N, 2)
    assert vis.shape == (B, N)
    uv_safe = np.where(vis[..., None], uv, 0.0)
    Xs = cam.lift(uv_safe)
    assert Xs.shape == (B, N, 3)
    Jp = cam.jacobian_project(X)
    Jl = cam.jacobian_lift(uv_safe)
    assert Jp.shape == (B, N, 2, 3)
    assert Jl.shape == (B, N, 3, 2)
    assert cam.liftable(uv_safe).shape == (B, N)
    for b in range(B):
        for n in range(N):
            x = X[b, n]
            np.testing.assert_array_equal(cam.visible(x[None])[0], vis[b, n])
            np.testing.assert_array_equal(cam.project(x[None])[0], uv[b, n])
            np.testing.assert_array_equal(cam.project(x), uv[b, n])  # a single (3,) point
            np.testing.assert_array_equal(cam.lift(uv_safe[b, n][None])[0], Xs[b, n])
            with np.errstate(all="ignore"):
                np.testing.assert_array_equal(cam.jacobian_project(x[None])[0], Jp[b, n])
            np.testing.assert_array_equal(cam.jacobian_lift(uv_safe[b, n][None])[0], Jl[b, n])


# ----------------------------------------------------------------------------- intrinsics
@SETTINGS
@given(cameras(), st.integers(0, 2**32 - 1))
def test_normalize_and_to_pixels_are_inverse_and_equal_K(cam, seed):
    rng = np.random.default_rng(seed)
    uv = rng.uniform(-2000, 3000, (10, 2))
    m = cam.normalize(uv)
    K = np.array([[cam.fx, cam.skew, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(cam.K, K, rtol=0, atol=0)
    ref = np.linalg.solve(K, np.c_[uv, np.ones(10)].T).T
    np.testing.assert_allclose(m, ref[:, :2], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(cam.to_pixels(m), uv, rtol=0, atol=1e-9)
    np.testing.assert_allclose(cam.normalize(cam.to_pixels(m)), m, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(cam.K @ cam.K_inv, np.eye(3), atol=1e-12)


# ----------------------------------------------------------------------------- constructors
def test_perspective_constructor():
    cam = UnifiedCamera.perspective(400.0, 410.0, 320.0, 240.0, width=640, height=480)
    assert cam.xi == 0.0
    assert (cam.width, cam.height) == (640, 480)
    X = np.array([[0.1, -0.2, 2.0]])
    np.testing.assert_allclose(cam.project(X)[0], [320 + 400 * 0.05, 240 - 410 * 0.1], rtol=1e-15)
    assert not cam.visible(np.array([[0.0, 0.0, -1.0]]))[0]


def test_fisheye_constructor():
    cam = UnifiedCamera.fisheye(300.0, 300.0, 320.0, 240.0, xi=1.7)
    assert cam.xi == 1.7
    # a fisheye sees behind its image plane (z_s down to −1/ξ)
    assert cam.visible(np.array([[1.0, 0.0, -0.5]]))[0]
    for bad in (1.0, 0.5, 0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match=r"\bxi\b"):
            UnifiedCamera.fisheye(300.0, 300.0, 320.0, 240.0, xi=bad)


GOOD = {"fx": 400.0, "fy": 400.0, "cx": 320.0, "cy": 240.0}


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("fx", 0.0),
        ("fx", -1.0),
        ("fy", 0.0),
        ("fx", math.nan),
        ("fy", math.inf),
        ("cx", math.nan),
        ("cy", -math.inf),
        ("xi", -0.1),
        ("xi", math.nan),
        ("skew", math.nan),
        ("width", 0),
        ("width", -640),
        ("width", 640.0),
        ("height", 0),
        ("max_angle_deg", 0.0),
        ("max_angle_deg", 181.0),
        ("max_angle_deg", math.nan),
    ],
)
def test_bad_parameters_raise_value_error_naming_them(name, value):
    kwargs = dict(GOOD, **{name: value})
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        UnifiedCamera(**kwargs)


def test_boundary_parameters_are_accepted():
    UnifiedCamera(**GOOD, xi=0.0, width=1, height=1, max_angle_deg=180.0)
    UnifiedCamera(**GOOD, xi=3.0, max_angle_deg=1e-3)
